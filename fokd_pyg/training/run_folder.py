"""One run per folder: who may train into ``config.out``, and what a run may find there.

* :func:`claim` locks ``out/.train.lock`` for the run. By default a second process is
  refused at once, naming the holder (its pid and command line); ``wait=True`` waits for
  it instead (the comparison harness reuses folders that another run may still train).
* :func:`prepare` decides under that lock what happens to the folder's files
  (:data:`RUN_FILES`): a folder that holds a run (``last.pt``) is refused unless the run
  resumes it or overwrites it (``overwrite`` deletes those files first); a checkpoint
  the run reads (the teacher, ``init_from``) may not live in the folder it writes; a
  resumed run must be the saved run: :func:`run_differences` compares the
  :data:`~fokd_pyg.training.config.RUN_DEFINING_FIELDS` and, for a distilled run, every
  distillation setting and the teacher's SHA-1. ``epochs`` may differ: the resumed run
  trains to the new number of epochs and its cosine schedule is re-anchored to it
  (:func:`~fokd_pyg.training.optim.retarget_schedule`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import Any

from fokd_pyg.files import LockHeld, OutputError, exclusive_lock
from fokd_pyg.training.checkpoint import load_checkpoint
from fokd_pyg.training.config import RUN_DEFINING_FIELDS, TrainConfig, with_defaults
from fokd_pyg.training.errors import CheckpointError, RunConflict

__all__ = ["RUN_FILES", "claim", "prepare", "run_differences"]

#: What a run writes into its folder (``overwrite`` deletes them first).
RUN_FILES = ("last.pt", "best.pt", "log.jsonl", "log.csv")
#: Fields a resumed run may change.
_MAY_CHANGE = ("epochs",)
#: Distillation settings that name a file rather than define the run (its bytes'
#: digest, ``teacher_sha1``, is compared instead).
_PATHS = ("teacher",)


@contextmanager
def claim(out: Path, wait: bool = False) -> Iterator[None]:
    """Hold the lock of run folder ``out`` (see the module docstring).

    Raises:
        RunConflict: without ``wait``, when another process holds it (naming it).
        OutputError: when the lock file cannot be written (naming it).
    """
    path = Path(out) / ".train.lock"
    if wait:
        lock = exclusive_lock(path, f"{out} is being trained by another process; waiting for it")
    else:
        busy = f"--out {out} is being trained by {{holder}}; wait for it or give another --out"
        lock = exclusive_lock(path, busy, wait=False)
    with ExitStack() as stack:
        try:
            stack.enter_context(lock)
        except LockHeld as exc:
            raise RunConflict(str(exc)) from None
        except OSError as exc:  # a read-only or full disk, before anything is trained
            reason = exc.strerror or str(exc)
            raise OutputError(exc.errno, f"cannot write {path}: {reason}") from exc
        yield


def run_differences(saved: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    """The run-defining differences of two config dicts, one ``"field (saved X, now Y)"``
    each (``distill.<setting>`` inside a distilled run's settings); ``epochs`` aside."""
    out: list[str] = []
    for key in RUN_DEFINING_FIELDS:
        if key in _MAY_CHANGE:
            continue
        a, b = saved.get(key), wanted.get(key)
        if key == "distill" and isinstance(a, dict) and isinstance(b, dict):
            for sub in sorted(set(a) | set(b)):
                if sub not in _PATHS and a.get(sub) != b.get(sub):
                    note = ": the teacher checkpoint changed" if sub == "teacher_sha1" else ""
                    out.append(f"distill.{sub} (saved {a.get(sub)!r}, now {b.get(sub)!r}{note})")
        elif a != b:
            out.append(f"{key} (saved {a!r}, now {b!r})")
    return out


def _same_folder(path: str, out: Path) -> bool:
    return Path(path).resolve().parent == out.resolve()


def prepare(
    config: TrainConfig,
    resume: bool = False,
    overwrite: bool = False,
    reads: dict[str, str | None] | None = None,
) -> dict[str, Any] | None:
    """Check and clear ``config.out`` for a run (hold :func:`claim` around it).

    Args:
        config: The run's config (as it will be saved).
        resume: Continue ``out/last.pt``; returns that checkpoint.
        overwrite: Delete the folder's :data:`RUN_FILES` first (a fresh run).
        reads: Checkpoints the run reads, option -> path (``{"teacher": ...}``).

    Returns:
        The checkpoint to resume, or None for a fresh run.

    Raises:
        RunConflict: naming the folder and the option that would resolve it.
        FileNotFoundError / CheckpointError: ``resume`` without a readable ``last.pt``.
    """
    out = Path(config.out)
    if resume and overwrite:
        raise RunConflict("--resume continues a run and --overwrite replaces it: give one")
    for option, path in (reads or {}).items():
        if path and _same_folder(path, out):
            raise RunConflict(
                f"--{option.replace('_', '-')} {path} lies in --out {out}, which this run "
                "writes (last.pt, best.pt, logs): give another --out"
            )
    last = out / "last.pt"
    if resume:
        ckpt = load_checkpoint(last)
        if not isinstance(ckpt.get("config"), dict) or "epoch" not in ckpt:
            raise CheckpointError(f"checkpoint {last} is not a fokd run checkpoint")
        differences = run_differences(with_defaults(ckpt["config"]), asdict(config))
        if differences:
            raise RunConflict(
                f"--resume: {last} is another run; it differs in " + "; ".join(differences)
            )
        return ckpt
    if last.exists() and not overwrite:
        raise RunConflict(
            f"--out {out} already holds a run ({last}); --resume continues it, --overwrite "
            "deletes it and starts afresh"
        )
    if overwrite:
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
    return None
