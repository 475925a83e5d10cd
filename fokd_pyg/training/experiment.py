"""Teacher / mapless / FOKD comparison under one budget (the demo and the efficacy
benchmark run this)."""

from __future__ import annotations

import json
import multiprocessing
import re
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import MISSING, asdict, fields, replace
from pathlib import Path
from typing import Any

import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.distill.run import DistillOptions, distill, distilled_run_config
from fokd_pyg.evaluate import evaluate
from fokd_pyg.training.checkpoint import load_checkpoint, load_trained, trained_weights
from fokd_pyg.training.config import RUN_DEFINING_FIELDS, TrainConfig, with_defaults
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.loop import train
from fokd_pyg.training.setup import load_dataset, with_data_timing

__all__ = [
    "ABLATIONS",
    "LAMBDA_GRID",
    "VARIANTS",
    "RUN_DEFINING_FIELDS",
    "ablations_for",
    "check_trained",
    "differing_fields",
    "logged_seconds",
    "compare",
    "gap_closed",
    "reusable_run",
    "teacher_config",
    "teacher_tag",
    "train_teachers",
    "weights_tag",
]

#: The paper's sensitivity grid: constant weights lambda_fd in {1, 10} x lambda_od in
#: {0.1, 1} for the whole run (no decay), beside ``FOKD``'s decayed schedules.
LAMBDA_GRID: dict[str, dict[str, Any]] = {
    f"FOKD fd={fd} od={od}": {"lambda_fd": fd, "lambda_od": od}
    for fd in ("1", "10")
    for od in ("0.1", "1")
}

#: FOKD variants of ``distill_efficacy.py --ablations``: name -> DistillOptions overrides.
ABLATIONS: dict[str, dict[str, Any]] = {
    "FOKD": {},
    "FOKD feature-only": {"output_kd": False},
    "FOKD output-only": {"feature_kd": False},
    "FOKD no-VR": {"variational": False},
    "FOKD no-decay": {"decay": False},
    **LAMBDA_GRID,
}


def ablations_for(backbone: str) -> dict[str, dict[str, Any]]:
    """:data:`ABLATIONS` without the grid cell that repeats ``FOKD no-decay``: the one
    whose constant weights are the epoch-0 values of ``backbone``'s ``paper_schedules``
    (HiVT: ``fd=10 od=1``)."""
    from fokd_pyg.distill.schedule import parse_schedule
    from fokd_pyg.nn.registry import backbone_class

    fd, od = getattr(backbone_class(backbone), "paper_schedules")  # noqa: B009
    start = (parse_schedule(fd)(0), parse_schedule(od)(0))
    return {
        name: flags
        for name, flags in ABLATIONS.items()
        if name not in LAMBDA_GRID
        or (float(flags["lambda_fd"]), float(flags["lambda_od"])) != start
    }


#: Further student variants for ``distill_efficacy.py --variants``: ``no KD`` trains on
#: ``L_pred`` alone, the control of ``--init-from-teacher`` (what the teacher's weights
#: give without any distillation loss); ``self-distilled`` is the FOKD recipe with the
#: comparison's mapless run as the teacher (trained as long as the map teacher): what
#: distillation gives without any map, so that FOKD's lead over it is the map's share.
VARIANTS: dict[str, dict[str, Any]] = {
    **ABLATIONS,
    "no KD": {"feature_kd": False, "output_kd": False},
    "self-distilled": {"mapless_teacher": True},
}


def gap_closed(
    teacher: dict[str, float], mapless: dict[str, float], student: dict[str, float]
) -> dict[str, float | None]:
    """Per metric ``(mapless - student) / (mapless - teacher)``.

    Every metric is lower-is-better. None where there is no gap to close: the teacher is
    not better than the mapless model (a ratio over a negative gap would read as progress
    whenever the student lies between the two).
    """
    out: dict[str, float | None] = {}
    for key in teacher:
        gap = mapless[key] - teacher[key]
        out[key] = (mapless[key] - student[key]) / gap if gap > 1e-12 else None
    return out


#: DistillOptions fields that change what the student learns, and their defaults.
_TAGGED_OPTIONS = {
    "lambda_fd": None,
    "lambda_od": None,
    "mode_kd": True,
    "tau": 0.5,
    "mode_matching": "index",
    "num_samples": 1,
    "init_from_teacher": False,
    "mapless_teacher": False,
}


def weights_tag(distill_options: dict[str, Any] | None) -> str:
    """``"_lambda_od-5-0-1-10"`` for distillation settings other than the backbone's
    (``lambda_fd`` / ``lambda_od`` given, ``mode_kd`` False -> ``"_no-mode-kd"``, ``tau``
    not 0.5, ``mode_matching`` not ``"index"``, ``num_samples`` not 1, ``init_from_teacher``
    -> ``"_init-from-teacher"``, ``mapless_teacher`` -> ``"_mapless-teacher"``), ``""`` for none:
    names the folders and results of students distilled with them."""
    options = distill_options or {}
    parts = []
    for key, default in _TAGGED_OPTIONS.items():
        value = options.get(key, default)
        if value == default:
            continue
        if key == "mode_kd":
            parts.append("_no-mode-kd")
        elif key in ("init_from_teacher", "mapless_teacher"):
            parts.append("_" + key.replace("_", "-"))
        else:
            parts.append(f"_{key}-{value}")
    return re.sub(r"[^\w-]+", "-", "".join(parts))


_DISTILL_DEFAULTS = {f.name: f.default for f in fields(DistillOptions) if f.default is not MISSING}


def reusable_run(out: Path, config: TrainConfig) -> str | None:
    """How far the run folder ``out`` already is for ``config``.

    Returns:
        ``"finished"`` when ``out/last.pt`` holds the last epoch of the same run,
        ``"partial"`` when it holds an earlier epoch of it (resume), else None (no
        checkpoint, or one of a run that differs in a :data:`RUN_DEFINING_FIELDS` field).
    """
    path = Path(out) / "last.pt"
    if not path.exists():
        return None
    ckpt = load_checkpoint(path)
    if differing_fields(dict(ckpt.get("config", {})), config):
        return None
    return "finished" if ckpt["epoch"] + 1 >= config.epochs else "partial"


def logged_seconds(folder: Path) -> float | None:
    """The summed epoch seconds of the run log in ``folder`` (its training time, over
    resumes), None without a log."""
    log = Path(folder) / "log.jsonl"
    if not log.is_file():
        return None
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    return float(sum(r.get("seconds", 0.0) for r in records))


def differing_fields(saved: dict[str, Any], config: TrainConfig) -> list[str]:
    """The :data:`RUN_DEFINING_FIELDS` in which the run that saved config dict ``saved``
    differs from the run ``config`` describes (fields the saved run predates at their
    defaults)."""
    saved = with_defaults(saved)
    if saved.get("distill"):
        # a run saved before a DistillOptions field existed ran with its default
        saved["distill"] = {**_DISTILL_DEFAULTS, **saved["distill"]}
    wanted = asdict(with_data_timing(config))  # as train() saves it
    return [key for key in RUN_DEFINING_FIELDS if saved.get(key) != wanted[key]]


def check_trained(path: str | Path, config: TrainConfig, role: str) -> str:
    """``path`` (a ``.pt`` checkpoint or ``.safetensors`` export) when it holds the run
    ``config`` describes, to stand in for training it.

    Raises:
        UserError: naming the file, the role and the fields that differ.
    """
    if not Path(path).is_file():
        raise UserError(f"{role} weights {path}: no such file")
    differ = differing_fields(dict(trained_weights(path)[1]), config)
    if differ:
        raise UserError(
            f"{role} weights {path} are not this comparison's {role} run: they differ in "
            + ", ".join(differ)
        )
    return str(path)


def _run_one(config: TrainConfig, options: DistillOptions | None) -> float:
    """Train (``options`` None) or distil one run into ``config.out``, reusing what is
    there; the seconds it took (0 for a finished run)."""
    start = time.perf_counter()
    # a distilled run saves the student's config, with the distillation settings in it
    probe = config if options is None else distilled_run_config(config, options)
    state = reusable_run(Path(config.out), probe)
    if state == "finished":
        return 0.0
    resume = state == "partial"
    # a folder of another run is trained afresh; one another process trains is waited for
    if options is None:
        train(config, resume=resume, overwrite=not resume, wait=True)
    else:
        distill(config, options, resume=resume, overwrite=not resume, wait=True)
    return time.perf_counter() - start


def _run_all(
    pending: dict[str, tuple[TrainConfig, DistillOptions | None]],
    jobs: int,
    threads: int | None,
    log: Callable[[str], None],
) -> dict[str, float]:
    """Run every ``name -> (config, options)`` of ``pending`` (see :func:`_run_one`),
    ``jobs`` at a time in spawned processes with ``threads // jobs`` threads each (one
    after the other in this process for ``jobs=1``); name -> seconds."""
    seconds: dict[str, float] = {}
    if jobs <= 1:
        for name, (cfg, opt) in pending.items():
            seconds[name] = _run_one(cfg, opt)
            log(f"{name}: trained in {seconds[name]:.0f} s")
        return seconds
    per_job = max(1, (threads or torch.get_num_threads()) // jobs)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = {
            name: pool.submit(_run_one, replace(cfg, threads=per_job, progress=False), opt)
            for name, (cfg, opt) in pending.items()
        }
        for name, future in futures.items():
            seconds[name] = future.result()
            log(f"{name}: trained in {seconds[name]:.0f} s")
    return seconds


def teacher_tag(base: TrainConfig, teacher_epochs: int | None) -> str:
    """``"_teacher-32ep"`` for a teacher trained for other than ``base.epochs``, else
    ``""``: ends the names of its folder, its students' folders and their results."""
    epochs = teacher_epochs or base.epochs
    return "" if epochs == base.epochs else f"_teacher-{epochs}ep"


def teacher_config(base: TrainConfig, root: Path, teacher_epochs: int | None = None) -> TrainConfig:
    """The map-based teacher of a comparison run in ``root``: ``base`` with the map
    input, trained for ``teacher_epochs`` (default ``base.epochs``) into ``root/teacher``
    (``root/teacher-32ep`` for a teacher trained longer or shorter than the rest)."""
    name = "teacher" + teacher_tag(base, teacher_epochs).removeprefix("_teacher")
    epochs = teacher_epochs or base.epochs
    return replace(base, input="map", epochs=epochs, out=str(Path(root) / name))


def train_teachers(
    configs: list[TrainConfig], jobs: int = 1, log: Callable[[str], None] = print
) -> dict[str, float]:
    """Train (or reuse, or resume) several teachers, ``jobs`` at a time: the teachers of
    all seeds of a comparison before their students, so that two teachers share a 2-core
    CPU instead of one teacher running alone. Folder -> seconds."""
    pending: dict[str, tuple[TrainConfig, DistillOptions | None]] = {
        cfg.out: (cfg, None) for cfg in configs
    }
    threads = configs[0].threads if configs else None
    return _run_all(pending, jobs, threads, log)


def compare(
    base: TrainConfig,
    val_data: str,
    root: Path,
    variants: dict[str, dict[str, Any]] | None = None,
    distill_options: dict[str, Any] | None = None,
    val_limit: int | None = None,
    log: Callable[[str], None] = print,
    jobs: int = 1,
    teacher_epochs: int | None = None,
    trained: dict[str, str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Train teacher, mapless baseline and FOKD variants with ``base``'s budget and seed,
    and evaluate each on ``val_data`` at K = 6 and, for ``base.num_modes`` above 6, also at
    that K (``minFDE_20`` beside ``minFDE_6``: the K = 6 metrics score a model's 6 most
    probable modes).

    A run folder that already holds the same run is reused: finished runs are not
    trained again and interrupted ones resume, so a stopped comparison continues.
    Runs live in ``root/<name>``; students distilled with ``lambda_fd`` / ``lambda_od``
    given in ``distill_options`` in ``root/<name>_lambda_od-<spec>`` (and so on), so that
    a comparison with other weights reuses the teacher and the mapless run and keeps
    the students of the backbone's weights.

    Args:
        jobs: Runs trained at once after the teacher (which goes first: the students
            need it), each in its own process with ``base.threads // jobs`` threads (or
            the machine's threads // jobs). On a 2-core CPU, ``jobs=2`` with one thread
            each trains about 1.3x more scenes per second than two runs in turn.
        teacher_epochs: Train the teacher this long instead of ``base.epochs`` (the
            mapless run and the students keep ``base.epochs``): the teacher is an input
            of distillation, trained once. Its folder is ``teacher-<n>ep`` and the
            students' folders end in ``_teacher-<n>ep``, so that they sit beside those of
            the same-budget teacher; the mapless run is shared.
        trained: ``"teacher"`` / ``"mapless"`` -> a checkpoint or ``.safetensors``
            export of that run (:func:`check_trained`: the same run-defining settings),
            used instead of training it: a comparison continued from shipped weights.

    Returns:
        name -> ``{"seconds", "ckpt", "metrics", "train_seconds"}`` (+ ``"gap_closed"``
        for FOKD runs); ``seconds`` is 0 for a run found finished, ``train_seconds`` the
        run log's summed epoch times (None for weights given in ``trained``).
    """
    root = Path(root)
    suffix = weights_tag(distill_options) + teacher_tag(base, teacher_epochs)

    def folder(name: str, suffix: str = "") -> Path:
        return root / re.sub(r"\W+", "-", (name + suffix).lower())

    runs: dict[str, dict[str, Any]] = {}
    teacher_cfg = teacher_config(base, root, teacher_epochs)
    mapless_cfg = replace(base, input="mapless", out=str(folder("mapless")))
    chosen = variants if variants is not None else {"FOKD": {}}
    # a self-distilled student needs the mapless run as its teacher: train it with the
    # teacher, before the students
    given = {"teacher": teacher_cfg, "mapless": mapless_cfg}
    for name, path in (trained or {}).items():
        runs[name] = {"seconds": 0.0, "ckpt": check_trained(path, given[name], name)}
    first: dict[str, tuple[TrainConfig, DistillOptions | None]] = {}
    if "teacher" not in runs:
        first["teacher"] = (teacher_cfg, None)
    if "mapless" not in runs and any(flags.get("mapless_teacher") for flags in chosen.values()):
        first["mapless"] = (mapless_cfg, None)
    seconds = _run_all(first, jobs, base.threads, log)
    for name, (cfg, _) in first.items():
        runs[name] = {"seconds": seconds[name], "ckpt": str(Path(cfg.out) / "last.pt")}
    pending: dict[str, tuple[TrainConfig, DistillOptions | None]] = {}
    if "mapless" not in runs:
        pending["mapless"] = (mapless_cfg, None)
    for name, flags in chosen.items():
        source = "mapless" if flags.get("mapless_teacher") else "teacher"
        options = DistillOptions(
            teacher=runs[source]["ckpt"], **{**(distill_options or {}), **flags}
        )
        pending[name] = (replace(base, out=str(folder(name, suffix))), options)
    ckpts = {name: str(Path(cfg.out) / "last.pt") for name, (cfg, _) in pending.items()}
    seconds = _run_all(pending, jobs, base.threads, log)
    runs.update({name: {"seconds": seconds[name], "ckpt": ckpts[name]} for name in pending})
    val_config = replace(base, limit=None)
    val = load_dataset(val_data, val_config, val_limit, progress=base.progress)
    loader = DataLoader(val, batch_size=base.batch_size)
    for entry in runs.values():
        model, _ = load_trained(entry["ckpt"], base.device)
        entry["metrics"] = evaluate(model, loader, device=base.device)
        if base.num_modes > 6:  # also at its own K (K = 6: its 6 most probable modes)
            entry["metrics"].update(evaluate(model, loader, k=base.num_modes, device=base.device))
        entry["train_seconds"] = logged_seconds(Path(entry["ckpt"]).parent)
    for name, entry in runs.items():
        if name not in ("teacher", "mapless"):
            entry["gap_closed"] = gap_closed(
                runs["teacher"]["metrics"], runs["mapless"]["metrics"], entry["metrics"]
            )
    return runs
