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
import json
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]

#: What ``--overwrite`` deletes (:data:`fokd_pyg.training.run_folder.RUN_FILES`).
_OVERWRITE_HELP = (
    "start afresh in an --out that holds a run: deletes its last.pt, best.pt, log.jsonl "
    "and log.csv first (without it, such a folder is refused)"
)
_RECIPE_HELP = (
    "where lr and epochs (for distill also lambda_fd, lambda_od and further distillation "
    "options) come from when not given: the backbone's recipes['default'] (measured to "
    "train at this library's scale) or recipes['paper'] (the published settings); "
    "see the backbone classes' recipes (default: default)"
)


def _user_error(text: str) -> Exception:
    from fokd_pyg.training.errors import UserError

    return UserError(text)


def _data_synth(args: argparse.Namespace) -> int:
    from fokd_pyg.data.scene_files import write_scenes
    from fokd_pyg.data.synthetic import SyntheticTown

    town = SyntheticTown(scenes=args.scenes, seed=args.seed, timing=args.timing)
    paths = write_scenes(town, args.out, progress=not args.quiet)
    print(f"wrote {len(paths)} scenes to {args.out}")
    return 0


def _data_stats(args: argparse.Namespace) -> int:
    from fokd_pyg.data.registry import open_source
    from fokd_pyg.data.stats import format_stats, plural, scene_stats

    source = open_source(args.source)
    stats = scene_stats(source, limit=args.limit, progress=not args.quiet)
    read = len(source) if args.limit is None else min(args.limit, len(source))
    print(f"{source.name}: {plural(len(source), 'scene')}, statistics of the first {read}")
    print(format_stats(stats))
    return 0


def _scene_of(spec: str, index: int) -> Any:
    from fokd_pyg.data.registry import open_source

    source = open_source(spec)
    if not 0 <= index < len(source):
        raise _user_error(f"--index {index} out of range: {source.name} has {len(source)} scenes")
    return source[index]


def _plot_scene(args: argparse.Namespace) -> int:
    from fokd_pyg.viz import plot_scene

    out = plot_scene(_scene_of(args.source, args.index), args.out, extent=args.extent)
    print(f"wrote {out}")
    return 0


def _train_config(args: argparse.Namespace, **overrides: Any) -> Any:
    """The run's :class:`TrainConfig`: flags given, else ``overrides``, else the recipe's
    lr / epochs, else the command line's defaults, else the config's."""
    from fokd_pyg.nn.registry import check_backbone_name
    from fokd_pyg.training import TrainConfig
    from fokd_pyg.training.options import cli_defaults, given_values
    from fokd_pyg.training.recipes import train_values

    given = given_values(TrainConfig, args)
    values = {**cli_defaults(TrainConfig), **overrides, **given}
    backbone = values.get("backbone", TrainConfig.backbone)
    check_backbone_name(backbone)
    values.update(train_values(backbone, args.recipe, given))
    return TrainConfig(**values)


def _train(args: argparse.Namespace) -> int:
    from fokd_pyg.training import check_config, train

    config = check_config(_train_config(args))
    train(config, resume=args.resume, overwrite=args.overwrite)
    return 0


def _distill(args: argparse.Namespace) -> int:
    from fokd_pyg.distill.run import DistillOptions, distill
    from fokd_pyg.training import trained_config
    from fokd_pyg.training.options import given_values
    from fokd_pyg.training.recipes import distill_values

    given = given_values(DistillOptions, args)
    teacher = trained_config(given["teacher"])
    # the student is the teacher's architecture on the teacher's data, unless told (a
    # backbone or number of modes other than the teacher's is refused by distill)
    taken = {"backbone": teacher.backbone, "num_modes": teacher.num_modes, "data": teacher.data}
    config = _train_config(args, input="mapless", **taken)
    options = DistillOptions(**distill_values(config.backbone, args.recipe, given))
    distill(config, options, resume=args.resume, overwrite=args.overwrite)
    return 0


def _plot_predictions(args: argparse.Namespace) -> int:
    from fokd_pyg.distill.goal_heatmap import GOAL_HEATMAP
    from fokd_pyg.nn.densetnt.heatmap import focal_goal_heatmap
    from fokd_pyg.predict import focal_prediction, run_name
    from fokd_pyg.training import load_trained
    from fokd_pyg.viz import plot_predictions

    scene = _scene_of(args.source, args.index)
    predictions, heatmaps = {}, {}
    for ckpt in args.ckpt:
        model, config = load_trained(ckpt)
        name = run_name(config)
        while name in predictions:
            name += "'"
        predictions[name] = focal_prediction(model, scene, config)
        if getattr(model, "output_distribution", None) == GOAL_HEATMAP:  # e.g. DenseTNT
            heatmaps[name] = focal_goal_heatmap(model, scene, config)
    out = plot_predictions(scene, predictions, args.out, extent=args.extent, heatmaps=heatmaps)
    print(f"wrote {out}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from torch_geometric.loader import DataLoader

    from fokd_pyg.data.registry import check_source
    from fokd_pyg.evaluate import evaluate, format_metrics
    from fokd_pyg.training import TrainConfig, load_dataset, load_trained, trained_config
    from fokd_pyg.training.options import cli_defaults, given_values
    from fokd_pyg.training.setup import check_timing, open_scenes

    settings = {**cli_defaults(TrainConfig), **given_values(TrainConfig, args)}
    batch_size = settings.get("batch_size", TrainConfig.batch_size)
    device = settings.get("device", TrainConfig.device)
    progress = settings.get("progress", True)
    configs = {ckpt: trained_config(ckpt) for ckpt in args.ckpt}  # every file read first
    needs_lanes = any(c.input == "map" for c in configs.values())
    check_source(args.data, needs_lanes=needs_lanes, label="--data")
    source = open_scenes(args.data, "--data")
    _check_goal_objective(args.goal_objective)
    models = {ckpt: load_trained(ckpt, device) for ckpt in args.ckpt}
    for ckpt, (model, _) in models.items():  # a timing mismatch fails before any graph
        check_timing(model, source, ckpt, args.data)
    goal_based = _set_goal_objective(models, args.goal_objective)
    rows = {}
    for ckpt, (model, config) in models.items():
        config.cache_dir = settings.get("cache_dir", TrainConfig.cache_dir)
        dataset = load_dataset(source, config, settings.get("limit"), progress, label="--data")
        loader = DataLoader(dataset, batch_size=batch_size)
        metrics = evaluate(
            model, loader, k=args.k, device=device, progress=progress, agents=args.agents
        )
        name = f"{Path(ckpt).parent.name}/{Path(ckpt).name}"
        if ckpt in goal_based:
            name += f" ({model.objective} goals)"
        rows[name] = metrics
    print(json.dumps(rows, indent=1) if args.json else format_metrics(rows))
    return 0


def _check_goal_objective(objective: str | None) -> None:
    """Refuse a ``--goal-objective`` that is not one of the goal-set objectives."""
    from fokd_pyg.nn.densetnt.model import OBJECTIVES

    if objective is not None and objective not in OBJECTIVES:
        raise _user_error(
            f"--goal-objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}"
        )


def _set_goal_objective(models: dict[str, Any], objective: str | None) -> set[str]:
    """Make the goal-based models (those with ``set_objective``: DenseTNT teachers) choose
    their goals by ``objective``; the checkpoints that are goal-based. A given objective
    with no goal-based checkpoint is an error."""
    goal_based = {c for c, (m, _) in models.items() if hasattr(m, "set_objective")}
    if objective is None:
        return goal_based
    if not goal_based:
        raise _user_error(
            "--goal-objective chooses the goals of a goal-based teacher (densetnt --input "
            "map), and no --ckpt is one"
        )
    for ckpt in goal_based:
        models[ckpt][0].set_objective(objective)
    return goal_based


def _export(args: argparse.Namespace) -> int:
    from fokd_pyg.training.export import export_trained

    out, sha256 = export_trained(args.ckpt, args.out)
    print(f"wrote {out} (sha256 {sha256})")
    return 0


def _predict(args: argparse.Namespace) -> int:
    from fokd_pyg.data.argoverse2 import Argoverse2
    from fokd_pyg.data.av2_submission import write_submission
    from fokd_pyg.training import load_trained
    from fokd_pyg.training.setup import check_timing, open_scenes

    if Path(args.out).suffix != ".parquet":
        raise _user_error(f"predict: --out {args.out} must end in .parquet")
    source = open_scenes(args.data, "--data")
    if not isinstance(source, Argoverse2):
        raise _user_error(f"predict: --data {args.data!r} is not an Argoverse 2 source (av2:DIR)")
    model, config = load_trained(args.ckpt)
    check_timing(model, source, args.ckpt, args.data)
    out = write_submission(model, source, config, args.out, progress=not args.quiet)
    print(f"wrote {out} ({len(source)} scenarios)")
    return 0


def _run_flags(parser: argparse.ArgumentParser) -> None:
    from fokd_pyg.training.recipes import RECIPES

    parser.add_argument("--resume", action="store_true", help="continue OUT/last.pt (same run)")
    parser.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    parser.add_argument("--recipe", default="default", choices=RECIPES, help=_RECIPE_HELP)


def _add_train(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    from fokd_pyg.distill.run import DistillOptions
    from fokd_pyg.training import TrainConfig
    from fokd_pyg.training.options import add_flags, default_text_of

    train = sub.add_parser(
        "train",
        parents=[common],
        help="train a backbone (map-based or mapless)",
        description="Train a backbone into --out. --resume continues the same run "
        "(its run-defining settings must match; more --epochs extend the cosine schedule, "
        "re-anchored at the resumed epoch).",
    )
    add_flags(train, TrainConfig, required=("out",))
    _run_flags(train)
    train.set_defaults(func=_train)
    dst = sub.add_parser(
        "distill",
        parents=[common],
        help="train a mapless student with a map-based teacher",
        description="Distil --teacher into a mapless student in --out. The backbone, the "
        "number of modes and the data are the teacher's unless given (a different "
        "backbone or number of modes is refused).",
    )
    teachers = "the teacher's"
    add_flags(
        dst,
        TrainConfig,
        skip=("input", "init_from"),
        required=("out",),
        default_text={"backbone": teachers, "num_modes": teachers, "data": teachers},
    )
    # a recipe's ``distill`` may set any distillation option
    recipe_may = {
        f.name: f"{default_text_of(f)}, or the backbone's recipe's"
        for f in fields(DistillOptions)
        if f.metadata.get("shown") is None and not f.metadata.get("required")
    }
    add_flags(dst, DistillOptions, default_text=recipe_may)
    _run_flags(dst)
    dst.set_defaults(func=_distill)
    ev = sub.add_parser(
        "eval", parents=[common], help="minADE/minFDE/MR/brier-minFDE of checkpoints"
    )
    ev.add_argument(
        "--ckpt", action="append", required=True, help="checkpoint, .pt or .safetensors (repeat)"
    )
    ev.add_argument("--data", required=True, help="evaluation data source spec")
    ev.add_argument("--k", type=_positive_int, default=6, help="modes scored (default: 6)")
    add_flags(ev, TrainConfig, names=("batch_size", "limit", "device", "cache_dir", "progress"))
    ev.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ev.add_argument(
        "--agents",
        default="focal",
        choices=("focal", "scored"),  # fokd_pyg.evaluate.AGENTS
        help="score the focal agents, or every scored agent (Argoverse 2's scored tracks "
        "with their whole future observed) (default: focal)",
    )
    ev.add_argument(
        "--goal-objective",
        default=None,
        metavar="OBJECTIVE",
        help="what a goal-based teacher's K goals minimise (densetnt --input map): "
        "miss_rate (the expected miss rate) or min_fde (the expected minFDE) "
        "(default: the checkpoint's own, miss_rate unless trained otherwise)",
    )
    ev.set_defaults(func=_eval)
    exp = sub.add_parser(
        "export",
        parents=[common],
        help="a checkpoint's trained network as one .safetensors file (weights + config)",
    )
    exp.add_argument("ckpt", help="checkpoint (.pt, or .safetensors)")
    exp.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    exp.set_defaults(func=_export)
    pre = sub.add_parser(
        "predict",
        parents=[common],
        help="an Argoverse 2 challenge submission (parquet) of a checkpoint's predictions",
    )
    pre.add_argument("--ckpt", required=True, help="checkpoint (.pt or .safetensors)")
    pre.add_argument("--data", required=True, help="Argoverse 2 source, av2:DIR")
    pre.add_argument("--out", required=True, type=Path, help="the .parquet file to write")
    pre.add_argument("--quiet", action="store_true", help="no progress bar")
    pre.set_defaults(func=_predict)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"value must be a positive integer, got {value}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"value must be an integer >= 0, got {value}")
    return value


def _positive_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"value must be a finite number > 0, got {text}")
    return value


def _demo(args: argparse.Namespace) -> int:
    from fokd_pyg.demo import run_demo

    run_demo(
        Path(args.out),
        scenes=args.scenes,
        seed=args.seed,
        quick=args.quick,
        epochs=args.epochs,
        backbone=args.backbone,
        lr=args.lr,
        threads=args.threads,
    )
    return 0


def _add_data(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    data = sub.add_parser("data", parents=[common], help="make, inspect and describe scene data")
    dsub = data.add_subparsers(dest="data_command", required=True)
    synth = dsub.add_parser("synth", parents=[common], help="write synthetic-town scenes")
    synth.add_argument("--out", required=True, type=Path, help="output folder (*.npz)")
    synth.add_argument("--scenes", type=_positive_int, default=1000, help="(default: 1000)")
    synth.add_argument("--seed", type=_nonneg_int, default=0)
    synth.add_argument("--timing", choices=["av1", "av2"], default="av1")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(func=_data_synth)
    stats = dsub.add_parser(
        "stats", parents=[common], help="per-scene statistics and simple baselines"
    )
    stats.add_argument("source", help="data source spec, e.g. synthetic or av1-mini:val")
    stats.add_argument("--limit", type=_positive_int, default=None, help="first N scenes only")
    stats.add_argument("--quiet", action="store_true")
    stats.set_defaults(func=_data_stats)


def _add_plot(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    plot = sub.add_parser(
        "plot", parents=[common], help="draw scenes and predictions (needs the viz extra)"
    )
    psub = plot.add_subparsers(dest="plot_command", required=True)
    scene = psub.add_parser(
        "scene", parents=[common], help="lanes, tracks, futures and proxies of one scene"
    )
    scene.add_argument("source")
    scene.add_argument("--index", type=_nonneg_int, default=0)
    scene.add_argument("--out", required=True, type=Path)
    scene.add_argument("--extent", type=_positive_float, default=60.0, help="half-width, m")
    scene.set_defaults(func=_plot_scene)
    pred = psub.add_parser(
        "predictions",
        parents=[common],
        help="several models' predictions side by side (a goal-based teacher's panel also "
        "shows its goal heat map)",
    )
    pred.add_argument("source")
    pred.add_argument(
        "--ckpt", action="append", required=True, help="checkpoint, .pt or .safetensors (repeat)"
    )
    pred.add_argument("--index", type=_nonneg_int, default=0)
    pred.add_argument("--out", required=True, type=Path)
    pred.add_argument("--extent", type=_positive_float, default=50.0)
    pred.set_defaults(func=_plot_predictions)


def build_parser() -> argparse.ArgumentParser:
    """The ``fokd`` argument parser (every subcommand)."""
    parser = argparse.ArgumentParser(
        prog="fokd",
        description="Map-to-mapless knowledge distillation for trajectory prediction.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    # ``--debug`` after the subcommand too (SUPPRESS: absent there leaves the top one)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_data(sub, common)
    _add_plot(sub, common)
    _add_train(sub, common)
    demo = sub.add_parser(
        "demo", parents=[common], help="the main job on the synthetic town (no download)"
    )
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--scenes", type=_positive_int, default=None, help="scenes in the town")
    demo.add_argument("--seed", type=_nonneg_int, default=0)
    demo.add_argument("--epochs", type=_positive_int, default=None, help="epochs per model")
    demo.add_argument("--backbone", default="track-mlp", help="e.g. track-mlp, hivt-64")
    demo.add_argument(
        "--lr",
        type=_positive_float,
        default=None,
        help="peak learning rate (default: the recipe's)",
    )
    demo.add_argument("--threads", type=_positive_int, default=None, help="torch CPU threads")
    demo.add_argument("--quick", action="store_true", help="a tiny version for smoke tests")
    demo.set_defaults(func=_demo)
    return parser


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


if __name__ == "__main__":
    sys.exit(main())
