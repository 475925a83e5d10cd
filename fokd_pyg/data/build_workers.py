"""The processes that build a graph cache's shards
(:class:`~fokd_pyg.data.dataset.SceneGraphDataset` with ``workers > 0``): their start-up,
the shard they build, and their safety nets.

A worker gets the parent's ``sys.path``, the pickled source and graph arguments, and its
share of the CPUs as torch threads (:func:`worker_init`); it builds whole shards
(:func:`worker_build`: graphs, encoded and written atomically) and ends itself when the run
that started it is gone (:func:`exit_with_parent`). :func:`reimported_main_script` tells a
dataset created by multiprocessing's re-import of an unguarded main script, which would
otherwise wait for the lock its parent holds.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import sys
import threading
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from fokd_pyg.data.shard_build import build_encoded_shard
from fokd_pyg.data.source import SceneSource, validates_scenes
from fokd_pyg.files import atomic_write
from fokd_pyg.graph import build_graph
from fokd_pyg.scene import SceneError

__all__ = [
    "WORKER",
    "build_shard",
    "exit_with_parent",
    "preload_modules",
    "reimported_main_script",
    "scene_error",
    "usable_cpus",
    "worker_build",
    "worker_init",
]


def exit_with_parent(pid: int, interval: float = 1.0) -> None:
    """End this (worker) process soon after process ``pid`` is gone: a watcher thread."""

    def watch() -> None:
        while True:
            time.sleep(interval)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                os._exit(3)
            except PermissionError:  # alive, another user's
                pass

    threading.Thread(target=watch, name="fokd-parent-watch", daemon=True).start()


def reimported_main_script() -> str | None:
    """The main script's path when this call runs inside multiprocessing's re-import of it,
    else None.

    A ``forkserver`` or ``spawn`` child (the forkserver preloading ``__main__``, or a
    worker preparing itself) re-runs the parent's main script as module ``__mp_main__``
    before it serves anything. A dataset built by that script's top-level code would then
    wait for the cache lock that the parent holds while the parent waits for this child.
    """
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name == "<module>" and frame.f_globals.get("__name__") == "__mp_main__":
            return str(frame.f_globals.get("__file__") or frame.f_code.co_filename)
        frame = frame.f_back  # type: ignore[assignment]
    return None


def preload_modules(source: Any) -> list[str]:
    """Modules for the forkserver to import once, so that each worker need not: this one
    (torch, PyG), the source's and those of the sources it wraps (``source.source``),
    and the modules the main script imported names from.

    Not ``"__main__"`` itself: Python before 3.14 ignores it, and where it works the
    server would run the main script, an unguarded one included. Each worker still
    re-runs the script, but its imports are then already done.
    """
    names = [__name__]
    for _ in range(4):
        names.append(type(source).__module__)
        source = getattr(source, "source", None)
        if source is None:
            break
    main = sys.modules.get("__main__")
    for value in list(vars(main).values()) if main is not None else []:
        name = value.__name__ if isinstance(value, types.ModuleType) else None
        name = name or getattr(value, "__module__", None)
        if isinstance(name, str) and name in sys.modules:
            names.append(name)
    return [n for n in dict.fromkeys(names) if n not in ("__main__", "__mp_main__", "builtins")]


WORKER: dict[str, Any] = {}


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def worker_init(sys_path: list[str], payload: bytes, parent: int, threads: int) -> None:
    # The parent's sys.path first (a forkserver on Python 3.11 does not pass it on), then
    # the source, whose class may live in a module only that path can import. A worker's
    # OS parent is the forkserver, which outlives a killed run: watch the run itself.
    # Each worker gets its share of the CPUs as torch threads: with torch's default (all
    # of them) k workers run k * CPUs threads, which oversubscribes the machine.
    sys.path[:0] = [p for p in sys_path if p not in sys.path]
    torch.set_num_threads(threads)
    WORKER.update(pickle.loads(payload))
    exit_with_parent(parent)


def build_shard(
    source: SceneSource,
    graph_kwargs: dict[str, Any],
    folder: Path,
    tag: str,
    shard: dict[str, Any],
    on_scene: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Build graphs ``shard['start']:+count``, write the shard file, return its manifest entry.

    The scenes are read one by one, then built together
    (:func:`~fokd_pyg.data.shard_build.build_encoded_shard`); a failure there is traced to
    its scene by building the graphs one by one, so that the error names it.
    """
    scenes = []
    # Validated once: by the source when it says so, else here.
    graph_kwargs = {"validate": not validates_scenes(source), **graph_kwargs}
    for index in range(shard["start"], shard["start"] + shard["count"]):
        try:
            scenes.append(source[index])
        except SceneError:
            raise
        except Exception as exc:
            raise RuntimeError(
                f"{source.name}: scene index {index}: reading: {type(exc).__name__}: {exc}"
            ) from exc
        if on_scene is not None:
            on_scene()
    try:
        encoded = build_encoded_shard(scenes, **graph_kwargs)
    except SceneError:
        raise
    except Exception:
        for index, scene in enumerate(scenes, start=shard["start"]):
            try:
                build_graph(scene, **graph_kwargs)
            except SceneError:
                raise
            except Exception as exc:
                raise RuntimeError(
                    f"{source.name}: scene index {index}: scene {scene.scene_id!r} "
                    f"(file {scene.source}): {type(exc).__name__}: {exc}"
                ) from exc
        raise
    buffer = io.BytesIO()
    torch.save(encoded, buffer)
    payload = buffer.getvalue()
    with atomic_write(folder / shard["file"]) as f:
        f.write(payload)
    return {**shard, "bytes": len(payload), "sha1": hashlib.sha1(payload).hexdigest()}


def worker_build(shard: dict[str, Any]) -> tuple[str, Any]:
    """``("ok", (manifest entry, CPU seconds of this process building it))`` or the parts
    of a :class:`SceneError`."""
    start = time.process_time()
    try:
        return "ok", (build_shard(shard=shard, **WORKER), time.process_time() - start)
    except SceneError as exc:  # its constructor does not survive pickling: send the parts
        return "scene_error", (exc.scene_id, exc.field, str(exc), exc.source)


def scene_error(scene_id: str, field: str, text: str, source: str | None) -> SceneError:
    exc = SceneError.__new__(SceneError)
    Exception.__init__(exc, text)
    exc.scene_id, exc.field, exc.source = scene_id, field, source
    return exc
