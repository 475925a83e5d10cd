"""The ``fokd`` argument parser: every subcommand, its flags and its handler
(:mod:`fokd_pyg.cli.commands`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import NoReturn

from fokd_pyg.cli.commands import (
    data_stats,
    data_synth,
    demo_command,
    distill_command,
    eval_command,
    export_command,
    plot_predictions_command,
    plot_scene_command,
    predict_command,
    train_command,
)

__all__ = ["OneLineParser", "build_parser"]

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
    train.set_defaults(func=train_command)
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
    dst.set_defaults(func=distill_command)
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
    ev.set_defaults(func=eval_command)
    exp = sub.add_parser(
        "export",
        parents=[common],
        help="a checkpoint's trained network as one .safetensors file (weights + config)",
    )
    exp.add_argument("ckpt", help="checkpoint (.pt, or .safetensors)")
    exp.add_argument("--out", required=True, type=Path, help="the .safetensors file to write")
    exp.set_defaults(func=export_command)
    pre = sub.add_parser(
        "predict",
        parents=[common],
        help="an Argoverse 2 challenge submission (parquet) of a checkpoint's predictions",
    )
    pre.add_argument("--ckpt", required=True, help="checkpoint (.pt or .safetensors)")
    pre.add_argument("--data", required=True, help="Argoverse 2 source, av2:DIR")
    pre.add_argument("--out", required=True, type=Path, help="the .parquet file to write")
    pre.add_argument("--quiet", action="store_true", help="no progress bar")
    pre.set_defaults(func=predict_command)


def _int_at_least(low: int, need: str) -> Callable[[str], int]:
    """An argparse type: an integer ``>= low`` (``need`` says so in the error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"value must be {need}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_nonneg_int = _int_at_least(0, "an integer >= 0")


def _positive_float(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"value must be a finite number > 0, got {text}")
    return value


def _add_data(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    data = sub.add_parser("data", parents=[common], help="make, inspect and describe scene data")
    dsub = data.add_subparsers(dest="data_command", required=True)
    synth = dsub.add_parser("synth", parents=[common], help="write synthetic-town scenes")
    synth.add_argument("--out", required=True, type=Path, help="output folder (*.npz)")
    synth.add_argument("--scenes", type=_positive_int, default=1000, help="(default: 1000)")
    synth.add_argument("--seed", type=_nonneg_int, default=0)
    synth.add_argument("--timing", choices=["av1", "av2"], default="av1")
    synth.add_argument("--quiet", action="store_true", help="no progress bar")
    synth.set_defaults(func=data_synth)
    stats = dsub.add_parser(
        "stats", parents=[common], help="per-scene statistics and simple baselines"
    )
    stats.add_argument("source", help="data source spec, e.g. synthetic or av1-mini:val")
    stats.add_argument("--limit", type=_positive_int, default=None, help="first N scenes only")
    stats.add_argument("--quiet", action="store_true")
    stats.set_defaults(func=data_stats)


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
    scene.set_defaults(func=plot_scene_command)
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
    pred.set_defaults(func=plot_predictions_command)


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose refusal of the command line is one line on stderr,
    ``fokd train: error: argument --epochs: ... (fokd train --help lists the options)``,
    and exit status 2, like every other user error of ``fokd`` (argparse's own prints
    its usage block first). Subcommand parsers are built with the same class."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help lists the options)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``fokd`` argument parser (every subcommand)."""
    parser = OneLineParser(
        prog="fokd",
        description="Map-to-mapless knowledge distillation for trajectory prediction.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    # ``--debug`` after the subcommand too (SUPPRESS: absent there leaves the top one)
    common = OneLineParser(add_help=False)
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
    demo.set_defaults(func=demo_command)
    return parser
