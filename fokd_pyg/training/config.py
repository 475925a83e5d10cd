"""The run configuration: everything a training or distillation run depends on.

Every field is declared with :func:`~fokd_pyg.training.options.option`: its help, its
check and its command-line flag live here and nowhere else (``fokd train`` builds its
flags from them). :func:`check_config` adds the checks that look beyond one field (the
backbone and data sources exist, a map model gets a source with lanes); the training
loop runs it before it opens any data.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, fields
from typing import Any

from fokd_pyg.nn.registry import BACKBONES
from fokd_pyg.training.options import FROM_RECIPE, check_fields, option

__all__ = ["INPUTS", "RUN_DEFINING_FIELDS", "TrainConfig", "check_config", "with_defaults"]

#: ``TrainConfig.input`` values (as :data:`fokd_pyg.nn.registry.INPUTS`).
INPUTS = ("map", "mapless")
DEVICES = ("cpu", "cuda")


@dataclass
class TrainConfig:
    """Everything a run depends on (saved in every checkpoint).

    ``init_from``: a checkpoint whose network starts this (plain, not distilled) run
    wherever ``state_dict`` key and shape agree (:func:`fokd_pyg.training.warm_start.warm_start`);
    None: fresh initialisation.
    """

    backbone: str = option("hivt-64", f"backbone: {', '.join(BACKBONES)}")
    input: str = option("map", "map-based teacher or mapless model", "choice", choices=INPUTS)
    data: str = option("synthetic", "training data source spec (fokd_pyg.data.registry)")
    val_data: str | None = option(None, "validation source, evaluated after every epoch")
    out: str = option("runs/train", "run folder (last.pt, best.pt, log.jsonl, log.csv)")
    epochs: int = option(64, "epochs", "positive_int", shown=FROM_RECIPE)
    batch_size: int = option(32, "scenes per batch", "positive_int")
    lr: float = option(5e-4, "peak learning rate, cosine-annealed per epoch", "nonneg_float",
                       shown=FROM_RECIPE)  # fmt: skip
    warmup_epochs: float = option(
        0.0, "linear learning-rate warm-up from 0 over this many epochs (may be fractional)",
        "nonneg_float", shown=FROM_RECIPE,
    )  # fmt: skip
    weight_decay: float = option(1e-4, "AdamW weight decay", "nonneg_float")
    num_modes: int = option(6, "predicted modes K", "positive_int")
    seed: int = option(0, "seed of every random generator", "nonneg_int")
    device: str = option("cpu", "torch device", "choice", choices=DEVICES)
    limit: int | None = option(None, "first N training scenes", "positive_int")
    val_limit: int | None = option(None, "first N validation scenes", "positive_int")
    cache_dir: str = option(".cache/fokd", "folder of the graph and teacher caches")
    cache_mmap: str = option(
        "auto", "memory-map the graph cache (auto: when it is larger than a quarter of RAM)",
        "choice", choices=("auto", "on", "off"),
    )  # fmt: skip
    preprocess_workers: int = option(
        0, "processes that build the graph cache (0: in this process)", "nonneg_int",
        cli_default=2,
    )  # fmt: skip
    radius: float = option(50.0, "graph edge radius in metres", "positive_float")
    proxy_stride: int = option(1, "every n-th track displacement is a proxy node", "positive_int")
    threads: int | None = option(None, "torch CPU threads", "positive_int")
    progress: bool = option(True, "no progress bars or per-epoch lines", "bool", flag="--quiet")
    tensorboard: bool = option(
        False, "also write each epoch's scalars as TensorBoard events in OUT/tensorboard "
        "(needs the tensorboard extra)", "bool",
    )  # fmt: skip
    shuffle: bool = option(True, "shuffle the training scenes", "bool", cli=False)
    model_kwargs: dict[str, Any] = option(
        help="backbone arguments as JSON, e.g. '{\"dropout\": 0}'", kind="json", factory=dict
    )
    distill: dict[str, Any] | None = option(None, "distillation settings", "json", cli=False)
    init_from: str | None = option(
        None, "start from this checkpoint's (.pt or .safetensors) weights where name and "
        "shape agree",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_fields(self)


#: Config fields that change what a run trains (others: paths, threads, logging).
RUN_DEFINING_FIELDS = (
    "backbone", "input", "data", "epochs", "batch_size", "lr", "warmup_epochs", "weight_decay",
    "num_modes",
    "seed", "limit", "radius", "proxy_stride", "shuffle", "model_kwargs", "distill",
    "init_from",
)  # fmt: skip


def check_config(config: TrainConfig) -> TrainConfig:
    """``config`` if its backbone exists and its data sources are well-formed, with lane
    nodes wherever a map model reads them; else a :class:`~fokd_pyg.training.errors.UserError`
    (or the registries' ``ValueError``) naming the field. Opens nothing."""
    from fokd_pyg.data.registry import check_source
    from fokd_pyg.nn.registry import check_backbone_name

    check_fields(config)
    check_backbone_name(config.backbone)
    # a distilled run's map-based teacher reads the training data's lanes
    teacher = (config.distill or {}).get("mapless_teacher") is False
    lanes = config.input == "map" or teacher
    check_source(config.data, needs_lanes=lanes, label="data")
    if config.val_data is not None:
        check_source(config.val_data, needs_lanes=config.input == "map", label="val_data")
    return config


def with_defaults(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved config dict with the fields it lacks at their defaults: a checkpoint written
    before a field existed ran with its default (e.g. ``warmup_epochs`` 0)."""
    defaults = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
    return {**defaults, **saved}
