"""Declared options: dataclass fields that carry their help, their check and their flag.

:class:`~fokd_pyg.training.config.TrainConfig` and
:class:`~fokd_pyg.distill.run.DistillOptions` declare every field with :func:`option`, so
that a field's default, its choices and its check are written once:

* :func:`check_fields` validates an instance (both dataclasses call it on construction);
* :func:`add_flags` adds one command-line flag per field (``--field-name``; a boolean
  that defaults to True becomes ``--no-field-name``), parsed with the same check, with
  the default in its help; a flag left out is absent from the parsed namespace, so that
  a caller can tell a given value from a default (:func:`given_values`).

Check kinds: ``positive_int``, ``nonneg_int``, ``nonneg_float``, ``positive_float``,
``choice`` (one of ``choices``), ``schedule`` (a :mod:`fokd_pyg.distill.schedule` spec
with finite integer epochs), ``json`` (a JSON object), ``names`` (a comma-separated
list), ``text`` and ``bool``. A field whose default is None also accepts None.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import MISSING, Field, field, fields
from typing import Any

from fokd_pyg.training.errors import UserError

__all__ = [
    "FROM_RECIPE",
    "add_flags",
    "check_fields",
    "check_schedule",
    "check_value",
    "cli_defaults",
    "default_text_of",
    "flag_name",
    "given_values",
    "option",
]

#: ``shown`` default of a field whose command-line default comes from the backbone's recipe.
FROM_RECIPE = "the backbone's recipe (--recipe)"


def option(
    default: Any = MISSING,
    help: str = "",
    kind: str = "text",
    *,
    choices: tuple[Any, ...] | None = None,
    factory: Any = MISSING,
    cli: bool = True,
    flag: str | None = None,
    cli_default: Any = MISSING,
    shown: str | None = None,
    required: bool = False,
) -> Any:
    """A dataclass field with its help, check kind and flag.

    Args:
        default / factory: The library default (as for :func:`dataclasses.field`).
        help: One line for ``--help``.
        kind: The check kind (module docstring).
        choices: The allowed values of a ``choice``.
        cli: False keeps the field off the command line.
        flag: The flag when not ``--field-name`` (``--quiet`` stores False in ``progress``).
        cli_default: The command line's default when it is not the library's.
        shown: What ``--help`` shows as the default, when not the default's value
            (e.g. :data:`FROM_RECIPE`).
        required: The flag must be given.
    """
    meta = {
        "help": help,
        "kind": kind,
        "choices": choices,
        "cli": cli,
        "flag": flag,
        "cli_default": cli_default,
        "shown": shown,
        "required": required,
    }
    if factory is not MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def flag_name(f: Field) -> str:
    """The flag of field ``f`` (``--no-x`` for a boolean that defaults to True)."""
    if f.metadata.get("flag"):
        return f.metadata["flag"]
    name = f.name.replace("_", "-")
    if f.metadata.get("kind") == "bool" and f.default is True:
        return f"--no-{name}"
    return f"--{name}"


def check_schedule(value: Any, label: str) -> str:
    """``value`` if it is a schedule spec whose values are finite and whose epochs are
    non-negative integers (``"10,0.1@10"``); else a :class:`UserError` naming ``label``."""
    text = str(value).strip() if isinstance(value, str) else None
    if not text:
        raise UserError(f"{label} must be a schedule such as '10,0.1@10', got {value!r}")
    for part in text.split(","):
        number, _, epoch = part.partition("@")
        for piece, what in ((number, "value"), (epoch, "epoch")):
            if what == "epoch" and not epoch:
                continue
            try:
                x = float(piece)
            except ValueError:
                x = math.nan
            ok = math.isfinite(x) and x >= 0 and (what == "value" or x == int(x))
            if not ok:
                need = "a finite number >= 0" if what == "value" else "an integer epoch >= 0"
                raise UserError(f"{label}: {piece.strip()!r} in {text!r} is not {need}")
    from fokd_pyg.distill.schedule import parse_schedule

    try:
        parse_schedule(text)
    except ValueError as exc:
        raise UserError(f"{label}: {exc}") from None
    return text


def _int(value: Any, label: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        need = "a positive integer" if low > 0 else "an integer >= 0"
        raise UserError(f"{label} must be {need}, got {value!r}")
    return value


def _float(value: Any, label: str, positive: bool) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value < 0 or (positive and value == 0):
        need = "a finite number > 0" if positive else "a finite number >= 0"
        raise UserError(f"{label} must be {need}, got {value!r}")
    return value


def check_value(f: Field, value: Any, label: str | None = None) -> Any:
    """``value`` if it passes field ``f``'s check; else a :class:`UserError` naming it."""
    label = label or f.name
    kind = f.metadata.get("kind", "text")
    if value is None and f.default is None:
        return value
    if kind in ("positive_int", "nonneg_int"):
        return _int(value, label, 1 if kind == "positive_int" else 0)
    if kind in ("positive_float", "nonneg_float"):
        return _float(value, label, kind == "positive_float")
    if kind == "choice":
        if value not in f.metadata["choices"]:
            raise UserError(f"{label} must be one of {f.metadata['choices']}, got {value!r}")
    elif kind == "schedule":
        return check_schedule(value, label)
    elif kind == "bool":
        if not isinstance(value, bool):
            raise UserError(f"{label} must be True or False, got {value!r}")
    elif kind == "json":
        if not isinstance(value, dict):
            raise UserError(f"{label} must be a JSON object (dict), got {value!r}")
    elif kind == "names":
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise UserError(f"{label} must be a non-empty list of names, got {value!r}")
    elif not isinstance(value, str) or not value:
        raise UserError(f"{label} must be a non-empty string, got {value!r}")
    return value


def check_fields(obj: Any) -> None:
    """Check every field of the dataclass instance ``obj`` (:func:`check_value`)."""
    owner = type(obj).__name__
    for f in fields(obj):
        if "kind" in f.metadata:
            check_value(f, getattr(obj, f.name), f"{owner}.{f.name}")


def _parser_of(f: Field) -> Any:
    """``text -> value`` for argparse, running the field's check."""
    kind = f.metadata.get("kind", "text")

    def parse(text: str) -> Any:
        try:
            if kind in ("positive_int", "nonneg_int"):
                try:
                    value: Any = int(text)
                except ValueError:
                    raise UserError(f"expected an integer, got {text!r}") from None
            elif kind in ("positive_float", "nonneg_float"):
                try:
                    value = float(text)
                except ValueError:
                    raise UserError(f"expected a number, got {text!r}") from None
            elif kind == "json":
                try:
                    value = json.loads(text)
                except json.JSONDecodeError as exc:
                    raise UserError(f"not JSON ({exc}): {text!r}") from None
            elif kind == "names":
                value = [t.strip() for t in text.split(",") if t.strip()]
            else:
                value = text
            return check_value(f, value, "value")
        except UserError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = kind  # argparse names the type in some messages
    return parse


def default_text_of(f: Field) -> str:
    """What ``--help`` shows as the default of field ``f``."""
    if f.metadata.get("shown"):
        return f.metadata["shown"]
    shown = f.metadata.get("cli_default", MISSING)
    if shown is MISSING:
        shown = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc,operator]
    if f.metadata.get("kind") == "json":
        shown = json.dumps(shown)
    return str(shown)


def add_flags(
    parser: argparse.ArgumentParser,
    cls: type,
    names: tuple[str, ...] | None = None,
    skip: tuple[str, ...] = (),
    required: tuple[str, ...] = (),
    default_text: dict[str, str] | None = None,
) -> None:
    """Add a flag for every command-line field of dataclass ``cls``.

    Args:
        parser: Where the flags go.
        cls: The dataclass.
        names: Only these fields, in this order (default: every command-line field).
        skip: Not these.
        required: These flags must be given (besides fields declared ``required``).
        default_text: Field -> what ``--help`` shows as the default, when it is not the
            field's (e.g. "the teacher's").

    Flags left out stay out of the parsed namespace (``default=argparse.SUPPRESS``).
    """
    by_name = {f.name: f for f in fields(cls) if f.metadata.get("cli")}
    chosen = [by_name[n] for n in names] if names is not None else list(by_name.values())
    for f in chosen:
        if f.name in skip:
            continue
        text = f.metadata["help"]
        flag = flag_name(f)
        kwargs: dict[str, Any] = {"dest": f.name, "default": argparse.SUPPRESS}
        if f.metadata["kind"] == "bool":
            inverted = flag.startswith("--no-") or f.metadata.get("flag")
            action = "store_false" if inverted else "store_true"
            parser.add_argument(flag, action=action, help=text, **kwargs)
            continue
        if f.metadata.get("required") or f.name in required:
            kwargs["required"] = True
        else:
            shown = (default_text or {}).get(f.name) or default_text_of(f)
            text = f"{text} (default: {shown})"
        if f.metadata["kind"] == "choice":
            kwargs["choices"] = f.metadata["choices"]
        parser.add_argument(flag, type=_parser_of(f), help=text, **kwargs)


def given_values(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """The fields of ``cls`` whose flags were given in ``args``: name -> value."""
    return {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}


def cli_defaults(cls: type) -> dict[str, Any]:
    """The fields of ``cls`` whose command-line default is not the library's: name ->
    that default."""
    out = {}
    for f in fields(cls):
        value = f.metadata.get("cli_default", MISSING)
        if value is not MISSING:
            out[f.name] = value
    return out
