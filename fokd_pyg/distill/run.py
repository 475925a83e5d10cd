"""``fokd distill``: train a mapless student with a trained map-based teacher.

:func:`distill` loads the teacher checkpoint, builds the student (same backbone and
arguments, mapless input), a :class:`~fokd_pyg.distill.Distiller` sized by one dry
forward, and trains it with :func:`fokd_pyg.training.loop.train`. With ``cache_teacher`` the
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
from torch_geometric.loader import DataLoader

from fokd_pyg.distill.distiller import Distiller, declared
from fokd_pyg.distill.output import MODE_MATCHINGS
from fokd_pyg.distill.schedule import Constant, parse_schedule
from fokd_pyg.distill.teacher_cache import (
    TeacherAnnotated,
    build_teacher_cache,
    teacher_outputs_from_batch,
)
from fokd_pyg.files import file_digest
from fokd_pyg.training import TrainConfig, build_model, load_trained, train, trained_config
from fokd_pyg.training.warm_start import warm_start

__all__ = ["DistillObjective", "DistillOptions", "distill", "distilled_run_config"]


@dataclass
class DistillOptions:
    """What ``fokd distill`` adds to a training configuration.

    Attributes:
        teacher: Path of the teacher's checkpoint (``fokd train --input map``).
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

    teacher: str
    taps: list[str] | None = None
    lambda_fd: str | None = None
    lambda_od: str | None = None
    decay: bool = True
    feature_kd: bool = True
    output_kd: bool = True
    variational: bool = True
    cache_teacher: bool = False
    num_samples: int = 1
    tau: float = 0.5
    mode_kd: bool = True
    mode_matching: str = "index"
    init_from_teacher: bool = False
    mapless_teacher: bool = False

    def __post_init__(self) -> None:
        if self.mode_matching not in MODE_MATCHINGS:
            raise ValueError(
                f"mode_matching must be one of {MODE_MATCHINGS}, got {self.mode_matching!r}"
            )


class DistillObjective(nn.Module):
    """A :class:`Distiller` as a training objective, reading a teacher cache when the
    batches carry one."""

    def __init__(self, distiller: Distiller, cache: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.distiller = distiller
        self._cache = cache  # {"path": Path, "key": dict} when the teacher is cached
        self.cached = False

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
        if dist.is_initialized() and dist.get_rank() != 0:
            dist.barrier()
            cache = build_teacher_cache(*args, self._cache["key"], device=device, progress=False)
        else:
            cache = build_teacher_cache(*args, self._cache["key"], device=device, progress=progress)
            if dist.is_initialized():
                dist.barrier()
        self.cached = True
        return TeacherAnnotated(dataset, cache)

    def forward(self, batch: Any, epoch: int = 0) -> dict[str, Tensor]:
        teacher = None
        if self.cached:
            teacher = teacher_outputs_from_batch(batch, self.distiller.feature_taps)
        return self.distiller(batch, epoch, teacher_outputs=teacher)


def _schedules(options: DistillOptions, teacher: nn.Module) -> tuple[Any, Any]:
    default_fd, default_od = declared(teacher, "paper_schedules", "teacher")
    fd = parse_schedule(options.lambda_fd or default_fd)
    od = parse_schedule(options.lambda_od or default_od)
    if not options.decay:
        fd, od = Constant(fd(0)), Constant(od(0))
    return fd, od


def _dataset_key(dataset: Any) -> Any:
    base, subset = dataset, None
    if isinstance(dataset, Subset):
        base = dataset.dataset
        subset = hashlib.sha1(json.dumps(list(dataset.indices)).encode()).hexdigest()
    return {"dataset": getattr(base, "key", repr(base)), "n": len(dataset), "subset": subset}


def student_config(config: TrainConfig, teacher_config: TrainConfig) -> TrainConfig:
    """``config`` with the teacher's backbone, modes and arguments and mapless input."""
    out = copy.deepcopy(config)
    out.backbone = teacher_config.backbone
    out.num_modes = teacher_config.num_modes
    out.model_kwargs = {**teacher_config.model_kwargs, **config.model_kwargs}
    out.input = "mapless"
    return out


def distilled_run_config(
    config: TrainConfig, options: DistillOptions, teacher_config: TrainConfig | None = None
) -> TrainConfig:
    """The config a distilled run trains under and saves: ``config`` with the teacher's
    backbone (:func:`student_config`) and ``options`` plus the teacher checkpoint's
    SHA-1 (``teacher_sha1``) in ``distill``."""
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
    out = student_config(config, teacher_config)
    # the teacher's bytes, not only its path, define the run: a teacher retrained in
    # place must not let an old student pass for its own
    out.distill = {**asdict(options), "teacher_sha1": file_digest(options.teacher)}
    return out


def distill(config: TrainConfig, options: DistillOptions, resume: bool = False) -> dict[str, Any]:
    """Distil the teacher of ``options`` into a mapless student trained by ``config``."""
    if config.init_from:
        raise ValueError(
            f"distill: init_from={config.init_from!r} is for plain training; a student "
            "starts from its teacher with init_from_teacher (fokd distill --init-from-teacher)"
        )
    teacher, teacher_config = load_trained(options.teacher, config.device)
    config = distilled_run_config(config, options, teacher_config)
    fd, od = _schedules(options, teacher)

    def factory(cfg: TrainConfig, train_set: Any) -> nn.Module:
        student = build_model(cfg).to(config.device)
        if options.init_from_teacher:
            done = warm_start(student, teacher)
            if cfg.progress:
                print(f"student initialised from the teacher: {done.summary()}")
        taps = options.taps or list(declared(teacher, "distill_taps", "teacher"))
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
                "version": 1,
                "teacher": file_digest(options.teacher),
                "data": _dataset_key(train_set),
                "taps": list(distiller.feature_taps),
                "dtype": "float16",
            }
            digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
            cache = {"path": Path(cfg.cache_dir) / "teacher" / f"{digest}.pt", "key": key}
        return DistillObjective(distiller, cache)

    torch.manual_seed(config.seed)
    return train(config, factory, resume=resume)
