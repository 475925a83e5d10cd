"""``fokd distill``: train a mapless student with a trained map-based teacher.

:func:`distill` reads the teacher checkpoint's config (weights-only, ``.pt`` or
``.safetensors``), checks that the student has the teacher's backbone and number of
modes, and trains it with :func:`fokd_pyg.training.loop.train`, which checks the run
folder (never the teacher's) before the teacher is loaded, the student built (same
backbone and arguments, mapless input) and a :class:`~fokd_pyg.distill.Distiller` sized
by one dry forward. With ``cache_teacher`` the
teacher's taps and outputs are computed once (:mod:`fokd_pyg.distill.teacher_cache`),
so that an epoch costs about a mapless epoch. The checkpoint's ``model`` is the bare
student: ``fokd eval`` reads it like any mapless model.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import Subset
from torch_geometric.data import HeteroData
from torch_geometric.loader import DataLoader

from fokd_pyg.distill.distiller import Distiller, declared
from fokd_pyg.distill.output import MODE_MATCHINGS
from fokd_pyg.distill.schedule import Constant, parse_schedule
from fokd_pyg.distill.teacher_cache import (
    CACHE_VERSION,
    TeacherAnnotated,
    TeacherCache,
    build_teacher_cache,
    teacher_outputs_from_batch,
)
from fokd_pyg.files import file_digest
from fokd_pyg.training import TrainConfig, build_model, load_trained, train, trained_config
from fokd_pyg.training.errors import UserError
from fokd_pyg.training.options import FROM_RECIPE, check_fields, option
from fokd_pyg.training.warm_start import warm_start

__all__ = ["DistillObjective", "DistillOptions", "distill", "distilled_run_config"]


@dataclass
class DistillOptions:
    """What ``fokd distill`` adds to a training configuration.

    Every field is declared with :func:`~fokd_pyg.training.options.option` (help, check,
    flag) and checked on construction; ``fokd distill`` builds its flags from them.

    Attributes:
        teacher: Path of the teacher's checkpoint (``fokd train --input map``; ``.pt`` or
            ``.safetensors``).
        taps: Feature taps to distil (None: the teacher's ``distill_taps``).
        lambda_fd: Feature-KD weight schedule spec (see :mod:`fokd_pyg.distill.schedule`);
            None: the teacher's ``paper_schedules[0]``.
        lambda_od: Output-KD weight schedule spec (None: ``paper_schedules[1]``).
        decay: False keeps both weights at their epoch-0 values (the "without decay"
            ablation).
        feature_kd / output_kd / variational: Switch the terms (ablations).
        cache_teacher: Precompute the teacher once (on disk under the cache folder).
        num_samples: Teacher samples per mode and step for output KD.
        tau: Mode cross-entropy temperature.
        mode_kd: False drops the mode cross-entropy from output KD (ablation).
        mode_matching: Output KD's mode pairing, ``"index"`` (the method),
            ``"trajectory"`` (nearest teacher mode, one-to-one) or ``"winner"`` (each
            teacher sample with its nearest student mode).
        init_from_teacher: Start the student from the teacher's weights wherever name
            and shape agree (:func:`~fokd_pyg.training.warm_start.warm_start`;
            not the paper's method, which starts from scratch).
        mapless_teacher: Accept a mapless teacher checkpoint (a control, not the
            method: self-distillation, where the teacher knows no more of the map than
            the student, separates what the map adds from what distillation alone does).
    """

    teacher: str = option(help="teacher checkpoint (.pt or .safetensors)", required=True)
    taps: list[str] | None = option(
        None, "features to distil, comma-separated", "names", shown="the backbone's distill_taps"
    )
    lambda_fd: str | None = option(
        None, "feature-KD weight schedule, e.g. 10,0.1@10", "schedule", shown=FROM_RECIPE
    )
    lambda_od: str | None = option(
        None, "output-KD weight schedule, e.g. 1,0.1@10,0.01@20", "schedule",
        shown=FROM_RECIPE,
    )  # fmt: skip
    decay: bool = option(True, "constant weights (their epoch-0 values)", "bool")
    feature_kd: bool = option(True, "no feature KD", "bool")
    output_kd: bool = option(True, "no output KD", "bool")
    variational: bool = option(True, "plain L2 feature KD", "bool")
    cache_teacher: bool = option(False, "precompute the teacher once", "bool")
    num_samples: int = option(1, "teacher samples per mode for output KD", "positive_int")
    tau: float = option(0.5, "mode cross-entropy temperature", "positive_float")
    mode_kd: bool = option(True, "output KD without the mode cross-entropy", "bool")
    mode_matching: str = option(
        "index", "output KD pairs mode i with teacher mode i (index, the method), with the "
        "nearest free teacher mode (trajectory), or each teacher sample with the nearest "
        "student mode (winner)", "choice", choices=MODE_MATCHINGS,
    )  # fmt: skip
    init_from_teacher: bool = option(
        False, "start the student from the teacher's weights where name and shape agree", "bool"
    )
    mapless_teacher: bool = option(
        False, "the teacher is a mapless model (the self-distillation control)", "bool"
    )

    def __post_init__(self) -> None:
        check_fields(self)


class DistillObjective(nn.Module):
    """A :class:`Distiller` as a training objective, reading a teacher cache when the
    batches carry one."""

    def __init__(self, distiller: Distiller, cache: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.distiller = distiller
        self._cache = cache  # {"path": Path, "key": dict} when the teacher is cached
        self.teacher_cache: TeacherCache | None = None  # once prepare_dataset built it

    @property
    def predictor(self) -> nn.Module:
        return self.distiller.student

    def prepare_dataset(self, dataset: Any, progress: bool = True) -> Any:
        """Attach the teacher cache to ``dataset`` (rank 0 builds it, others wait)."""
        if self._cache is None:
            return dataset
        teacher = self.distiller.teacher
        assert teacher is not None
        args = (teacher, dataset, list(self.distiller.feature_taps), self._cache["path"])
        device = next(teacher.parameters()).device
        key = self._cache["key"]
        with random_stream_kept(device):  # its loader draws a seed
            if dist.is_initialized() and dist.get_rank() != 0:
                dist.barrier()
                cache = build_teacher_cache(*args, key, device=device, progress=False)
            else:
                cache = build_teacher_cache(*args, key, device=device, progress=progress)
                if dist.is_initialized():
                    dist.barrier()
        self.teacher_cache = cache
        return TeacherAnnotated(dataset, cache, attach_rows=False)

    def forward(self, batch: HeteroData, epoch: int = 0) -> dict[str, Tensor]:
        teacher = None
        if self.teacher_cache is not None:
            taps = self.distiller.feature_taps
            teacher = teacher_outputs_from_batch(batch, taps, self.teacher_cache)
        return self.distiller(batch, epoch, teacher_outputs=teacher)


def random_stream_kept(device: torch.device) -> Any:
    """A context in which random draws (CPU, and ``device``'s when it is a GPU) leave the
    global generators as they were: distillation's own set-up then does not shift the
    student's dropout masks away from those of a plain run of its seed."""
    return torch.random.fork_rng(devices=[device.index or 0] if device.type == "cuda" else [])


def _schedules(options: DistillOptions, teacher: nn.Module) -> tuple[Any, Any]:
    default_fd, default_od = declared(teacher, "paper_schedules", "teacher")
    fd = parse_schedule(default_fd if options.lambda_fd is None else options.lambda_fd)
    od = parse_schedule(default_od if options.lambda_od is None else options.lambda_od)
    if not options.decay:
        fd, od = Constant(fd(0)), Constant(od(0))
    return fd, od


def _dataset_key(dataset: Any) -> Any:
    base, subset = dataset, None
    if isinstance(dataset, Subset):
        base = dataset.dataset
        subset = hashlib.sha1(json.dumps(list(dataset.indices)).encode()).hexdigest()
    return {"dataset": getattr(base, "key", repr(base)), "n": len(dataset), "subset": subset}


def student_config(
    config: TrainConfig, teacher_config: TrainConfig, teacher: str = "the teacher"
) -> TrainConfig:
    """``config`` with the teacher's backbone arguments and mapless input.

    Raises:
        UserError: when ``config``'s backbone or number of modes is not the teacher's
            (naming both): the student is the teacher's architecture without the map.
    """
    for name, flag in (("backbone", "--backbone"), ("num_modes", "--num-modes")):
        mine, theirs = getattr(config, name), getattr(teacher_config, name)
        if mine != theirs:
            raise UserError(
                f"{flag} {mine} differs from teacher {teacher}'s {name} {theirs}; the "
                f"student must have its teacher's {name} (leave {flag} out to take it)"
            )
    out = copy.deepcopy(config)
    out.model_kwargs = {**teacher_config.model_kwargs, **config.model_kwargs}
    out.input = "mapless"
    return out


def distilled_run_config(
    config: TrainConfig, options: DistillOptions, teacher_config: TrainConfig | None = None
) -> TrainConfig:
    """The config a distilled run trains under and saves: ``config`` with the teacher's
    backbone arguments (:func:`student_config`) and ``options`` plus the teacher
    checkpoint's SHA-1 (``teacher_sha1``) in ``distill``."""
    if teacher_config is None:
        teacher_config = trained_config(options.teacher)
    wanted = "mapless" if options.mapless_teacher else "map"
    if teacher_config.input != wanted:
        hint = (
            "mapless_teacher=True (--mapless-teacher) asks for a mapless one"
            if options.mapless_teacher
            else "a teacher must be map-based (fokd train --input map; a mapless teacher "
            "is the self-distillation control, --mapless-teacher)"
        )
        raise ValueError(
            f"teacher checkpoint {options.teacher} is a {teacher_config.input} model; {hint}"
        )
    out = student_config(config, teacher_config, options.teacher)
    # the teacher's bytes, not only its path, define the run: a teacher retrained in
    # place must not let an old student pass for its own
    out.distill = {**asdict(options), "teacher_sha1": file_digest(options.teacher)}
    return out


def distill(
    config: TrainConfig,
    options: DistillOptions,
    resume: bool = False,
    overwrite: bool = False,
    wait: bool = False,
) -> dict[str, Any]:
    """Distil the teacher of ``options`` into a mapless student trained by ``config``.

    ``config.backbone`` and ``config.num_modes`` must be the teacher's. ``resume``,
    ``overwrite`` and ``wait`` are :func:`~fokd_pyg.training.loop.train`'s; the run
    folder may not be the teacher's folder. The teacher is loaded once the run folder
    and the config have been checked.
    """
    if config.init_from:
        raise UserError(
            f"distill: init_from={config.init_from!r} is for plain training; a student "
            "starts from its teacher with init_from_teacher (fokd distill --init-from-teacher)"
        )
    config = distilled_run_config(config, options)

    def factory(cfg: TrainConfig, train_set: Any) -> nn.Module:
        with torch.random.fork_rng(devices=[]):  # the student's init does not depend on it
            teacher, _ = load_trained(options.teacher, config.device)
        fd, od = _schedules(options, teacher)
        student = build_model(cfg).to(config.device)
        if options.init_from_teacher:
            done = warm_start(student, teacher)
            if cfg.progress:
                print(f"student initialised from the teacher: {done.summary()}")
        taps = options.taps or list(declared(teacher, "distill_taps", "teacher"))
        # The distiller's set-up (a loader's seed draw for its example batch, the example
        # forward, in which dropout draws, its adapters' initialisation) leaves the random
        # stream where the student's initialisation left it: the student then trains on
        # the same batches' dropout masks as a plain run of its seed, and without KD it
        # is that run, weight for weight.
        with random_stream_kept(torch.device(config.device)):
            example = next(iter(DataLoader(train_set, batch_size=min(4, len(train_set)))))
            distiller = Distiller.from_example(
                teacher,
                student,
                example.to(config.device),
                feature_taps=taps if options.feature_kd else (),
                feature_kd=options.feature_kd,
                output_kd=options.output_kd,
                variational=options.variational,
                lambda_fd=fd,
                lambda_od=od,
                num_samples=options.num_samples,
                tau=options.tau,
                mode_kd=options.mode_kd,
                mode_matching=options.mode_matching,
            )
        cache = None
        if options.cache_teacher:
            key = {
                "version": CACHE_VERSION,
                "teacher": file_digest(options.teacher),
                "data": _dataset_key(train_set),
                "taps": list(distiller.feature_taps),
                "dtype": "float16",
            }
            digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
            cache = {"path": Path(cfg.cache_dir) / "teacher" / f"{digest}.pt", "key": key}
        return DistillObjective(distiller, cache)

    torch.manual_seed(config.seed)
    reads: dict[str, str | None] = {"teacher": options.teacher}
    return train(config, factory, resume=resume, overwrite=overwrite, wait=wait, reads=reads)
