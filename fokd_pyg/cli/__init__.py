"""The ``fokd`` command: data, plots, training, evaluation, distillation, export, demo.

Run ``fokd --help`` or ``fokd COMMAND --help``. Every ``SOURCE`` is a spec of
:mod:`fokd_pyg.data.registry` (``synthetic``, ``av1-mini:val``, ``av2:DIR``, ...).

The flags of ``train``, ``distill`` and ``eval`` are built from the fields of
:class:`~fokd_pyg.training.config.TrainConfig` and
:class:`~fokd_pyg.distill.run.DistillOptions` (:mod:`fokd_pyg.training.options`), which
hold their defaults, choices and checks. ``lr``, ``epochs`` and the distillation
settings left out come from the backbone's recipe (``--recipe``,
:mod:`fokd_pyg.training.recipes`).

A mistake in what was asked (a bad value, a missing file, a refused run folder, a
NaN loss) prints one line, ``fokd: error: ...``, and exits with status 2, as argparse
does; a file that cannot be written (disk full, read-only) prints one line naming it and
exits with status 1. ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from fokd_pyg.cli.parser import build_parser

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]


def _is_user_error(exc: BaseException) -> bool:
    """A mistake in the request: the library's own errors, and ValueError /
    FileNotFoundError / KeyError raised by fokd_pyg code (not by a bug in a dependency)."""
    from fokd_pyg.training.errors import UserError

    if isinstance(exc, UserError):
        return True
    if not isinstance(exc, (ValueError, FileNotFoundError, KeyError)):
        return False
    frames = traceback.extract_tb(exc.__traceback__)
    return bool(frames) and "fokd_pyg" in Path(frames[-1].filename).parts


def _message(exc: BaseException) -> str:
    """The error as one line (an ``OSError`` without its ``[Errno N]`` prefix)."""
    text: object = str(exc)
    if isinstance(exc, KeyError) and exc.args:
        text = exc.args[0]
    elif isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror + (f": {exc.filename}" if exc.filename else "")
    return " ".join(str(text).split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fokd``; the exit status (2 for a mistake in the request, see the module
    docstring)."""
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except Exception as exc:
        from fokd_pyg.files import OutputError

        if args.debug or not (_is_user_error(exc) or isinstance(exc, OutputError)):
            raise
        print(f"fokd: error: {_message(exc)}", file=sys.stderr)
        return 1 if isinstance(exc, OutputError) else 2
