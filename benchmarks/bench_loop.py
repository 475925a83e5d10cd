"""The real training loop against its micro-benchmark, and a FOKD epoch against a mapless one.

``bench_models.py`` times a bare training step (forward, backward, AdamW) over batches
collated beforehand. ``fokd train`` also draws shuffled batches from the dataset, collates
them, checks the loss is finite and logs. This runs, interleaved on the same scenes and
threads:

* ``bench``: the bare step over the batches an epoch of the loop would draw (the same
  shuffle), collated beforehand, timed in total;
* ``loop``: one epoch of :func:`fokd_pyg.training.train` (its own per-epoch timer);
* ``collate``: drawing and collating those batches alone;
* with ``--distill``: one epoch of a FOKD student with a cached teacher
  (:func:`fokd_pyg.distill.run.distill`) and one with the teacher run live on every
  batch, against a mapless epoch, all through the loop (the cached epoch reads a cache
  built before the timed rounds); and, outside the loop, the teacher's forward pass alone
  (eval mode, no grad) over the same batches against the bare mapless step: ``1 +`` their
  ratio is what a live-teacher epoch costs at least, whatever the loop does.

and prints scenes/s and the ratios; results go to ``benchmarks/results/loop.json``.

    python benchmarks/bench_loop.py --scenes 640 --repeats 3 --threads 1
    python benchmarks/bench_loop.py --scenes 640 --repeats 3 --threads 1 --distill
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from results_file import commit_label, write_json
from torch_geometric.loader import DataLoader

from fokd_pyg.training import TrainConfig, load_dataset, load_trained, train
from fokd_pyg.training.objective import PredictionObjective
from fokd_pyg.training.optim import build_optimizer
from fokd_pyg.training.setup import build_model

RESULTS = Path(__file__).parent / "results" / "loop.json"


def epoch_batches(dataset: Any, config: TrainConfig) -> list[Any]:
    """The batches, in order, that epoch 0 of :func:`train` draws (same sampler, seed)."""
    from torch.utils.data.distributed import DistributedSampler

    sampler: DistributedSampler[Any] = DistributedSampler(
        dataset, num_replicas=1, rank=0, shuffle=True, seed=config.seed
    )
    sampler.set_epoch(0)
    return list(DataLoader(dataset, batch_size=config.batch_size, sampler=sampler))


def bench_epoch(config: TrainConfig, batches: list[Any]) -> float:
    """Seconds of the bare steps over ``batches`` (a fresh model, as the loop's epoch 0)."""
    torch.manual_seed(config.seed)
    objective = PredictionObjective(build_model(config))
    optimizer, _ = build_optimizer(objective, config.lr, config.weight_decay, config.epochs)
    objective.train()
    start = time.perf_counter()
    for batch in batches:
        loss = objective(batch, 0)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return time.perf_counter() - start


def teacher_forward_epoch(teacher: Path, batches: list[Any]) -> float:
    """Seconds of the trained teacher's forward passes alone over ``batches`` (eval mode,
    no grad: what a live-teacher step adds to the student's step)."""
    model, _ = load_trained(teacher)
    model.eval()
    start = time.perf_counter()
    with torch.no_grad():
        for batch in batches:
            model(batch)
    return time.perf_counter() - start


def collate_epoch(dataset: Any, config: TrainConfig) -> float:
    start = time.perf_counter()
    epoch_batches(dataset, config)
    return time.perf_counter() - start


def loop_epoch(config: TrainConfig, folder: Path) -> float:
    """The loop's own seconds for epoch 0 of a fresh run in ``folder``."""
    config.out = str(folder)
    train(config)
    record = json.loads((folder / "log.jsonl").read_text().splitlines()[0])
    return float(record["seconds"])


def distill_epoch(config: TrainConfig, teacher: Path, folder: Path, cached: bool = True) -> float:
    """The loop's own seconds for epoch 0 of a FOKD run in ``folder``; ``cached``: the
    teacher's outputs read from its cache, else the teacher run on every batch."""
    from fokd_pyg.distill.run import DistillOptions, distill

    config.out = str(folder)
    distill(config, DistillOptions(teacher=str(teacher), cache_teacher=cached))
    record = json.loads((folder / "log.jsonl").read_text().splitlines()[0])
    return float(record["seconds"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="av1-mini:train")
    parser.add_argument("--scenes", type=int, default=640, help="first N scenes")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--distill", action="store_true", help="also FOKD vs mapless epochs")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base = dict(
        backbone=args.backbone,
        data=args.data,
        limit=args.scenes,
        epochs=1,
        lr=5e-3,
        threads=args.threads,
        progress=False,
        cache_dir=args.cache_dir,
    )
    teacher_cfg = TrainConfig(input="map", **base)  # type: ignore[arg-type]
    mapless_cfg = TrainConfig(input="mapless", **base)  # type: ignore[arg-type]
    dataset = load_dataset(args.data, teacher_cfg, args.scenes, progress=False)
    batches = epoch_batches(dataset, teacher_cfg)
    times: dict[str, list[float]] = {"bench": [], "loop": [], "collate": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        teacher = root / "teacher"
        if args.distill:
            times.update(
                mapless_loop=[],
                fokd_loop=[],
                fokd_live_loop=[],
                mapless_bench=[],
                teacher_forward=[],
            )
            loop_epoch(TrainConfig(**{**vars(teacher_cfg)}), teacher)
            distill_epoch(TrainConfig(**{**vars(mapless_cfg)}), teacher / "last.pt", root / "w")
        for i in range(args.repeats):
            times["bench"].append(bench_epoch(teacher_cfg, batches))
            times["loop"].append(loop_epoch(TrainConfig(**vars(teacher_cfg)), root / f"l{i}"))
            times["collate"].append(collate_epoch(dataset, teacher_cfg))
            if args.distill:
                cfg = TrainConfig(**vars(mapless_cfg))
                times["mapless_loop"].append(loop_epoch(cfg, root / f"m{i}"))
                cfg = TrainConfig(**vars(mapless_cfg))
                times["fokd_loop"].append(distill_epoch(cfg, teacher / "last.pt", root / f"f{i}"))
                cfg = TrainConfig(**vars(mapless_cfg))
                live = distill_epoch(cfg, teacher / "last.pt", root / f"v{i}", cached=False)
                times["fokd_live_loop"].append(live)
                times["mapless_bench"].append(bench_epoch(mapless_cfg, batches))
                times["teacher_forward"].append(teacher_forward_epoch(teacher / "last.pt", batches))
    scenes = len(dataset)
    medians = {k: statistics.median(v) for k, v in times.items()}
    rate = {k: scenes / v for k, v in medians.items()}
    result: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d"),
        "commit": commit_label(),
        "command": "python benchmarks/bench_loop.py "
        + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if not isinstance(v, bool)
        )
        + (" --distill" if args.distill else ""),
        "load_average": os.getloadavg(),
        "scenes": scenes,
        "seconds": times,
        "scenes_per_s": rate,
        "loop_over_bench": rate["loop"] / rate["bench"],
        "collate_share_of_loop": medians["collate"] / medians["loop"],
    }
    print(
        f"{args.backbone}, {scenes} scenes, {args.threads} thread(s): bench {rate['bench']:.1f}, "
        f"loop {rate['loop']:.1f} scenes/s (loop / bench {result['loop_over_bench']:.3f}); "
        f"collation {medians['collate'] * 1e3 / len(batches):.1f} ms per batch "
        f"({result['collate_share_of_loop'] * 100:.1f} % of the loop's epoch)"
    )
    if args.distill:
        result["fokd_over_mapless_seconds"] = medians["fokd_loop"] / medians["mapless_loop"]
        live = medians["fokd_live_loop"] / medians["mapless_loop"]
        result["fokd_live_over_mapless_seconds"] = live
        floor = 1 + medians["teacher_forward"] / medians["mapless_bench"]
        result["live_floor_teacher_forward_over_mapless_step"] = floor
        print(
            f"FOKD epoch / mapless epoch: cached teacher "
            f"{result['fokd_over_mapless_seconds']:.3f}, live teacher {live:.3f} (its floor, "
            f"1 + teacher forward / mapless step: {floor:.3f})"
        )
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
