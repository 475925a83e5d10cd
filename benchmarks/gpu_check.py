"""GPU check: one short script that exercises what training and inference do on a GPU.

On one device it runs, and times:

1. a HiVT-64 training slice: ``--steps`` optimiser steps on distinct batches of 32;
2. the distillation step, with the teacher live and with its outputs cached (the teacher
   run once beforehand, as the teacher cache does);
3. inference latency at batch 1 and batch 32 (medians);
4. the same forward under ``torch.autocast(dtype=torch.bfloat16)`` (max difference to fp32);
5. training steps through ``DistributedDataParallel`` in a one-process group (``nccl``
   on CUDA, ``gloo`` on the CPU).

It prints scenes/s and latencies and writes ``benchmarks/results/gpu.json`` (on CUDA;
elsewhere only with ``--out``). Data: AV1
mini train (``$FOKD_DATA``) or the synthetic town (``--data synthetic:scenes=256``).
``--device cpu`` runs the same code on the CPU (a smoke check of the script itself).

    python benchmarks/gpu_check.py --device cuda
    python benchmarks/gpu_check.py --device cpu --data synthetic:scenes=64 --steps 2 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from results_file import write_json
from torch_geometric.loader import DataLoader

from fokd_pyg.distill import Distiller
from fokd_pyg.training import TrainConfig, load_dataset
from fokd_pyg.training.objective import PredictionObjective
from fokd_pyg.training.optim import build_optimizer

RESULTS = Path(__file__).parent / "results" / "gpu.json"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn: Callable[[], Any], device: torch.device, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls after one warm-up call."""
    fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _batches(dataset: Any, size: int, count: int, device: torch.device) -> list[Any]:
    loader = DataLoader(dataset, batch_size=size, shuffle=False)
    out = []
    for batch in loader:
        out.append(batch.to(device))
        if len(out) == count:
            break
    return out


def training_slice(backbone: str, batches: list[Any], device: torch.device) -> dict[str, float]:
    """Scenes/s of optimiser steps, each on the next distinct batch."""
    from fokd_pyg.nn.registry import build_backbone

    model = build_backbone(backbone, "map").to(device)
    objective = PredictionObjective(model).train()
    optimizer, _ = build_optimizer(objective, 5e-3)
    _sync(device)
    start = time.perf_counter()
    scenes = 0
    for batch in batches:
        loss = objective(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scenes += int(batch.num_graphs)
    _sync(device)
    return {"train_scenes_per_s": scenes / (time.perf_counter() - start)}


def distill_steps(backbone: str, batches: list[Any], device: torch.device) -> dict[str, float]:
    """Scenes/s of distillation steps with the teacher live and with cached outputs."""
    from fokd_pyg.nn.registry import build_backbone

    teacher = build_backbone(backbone, "map").to(device).eval()
    student = build_backbone(backbone, "mapless").to(device)
    distiller = Distiller.from_example(teacher, student, batches[0]).to(device)
    optimizer, _ = build_optimizer(distiller, 5e-3)
    cached = [distiller.run_teacher(b) for b in batches]
    out = {}
    for name, teacher_outputs in (("live", [None] * len(batches)), ("cached", cached)):
        _sync(device)
        start = time.perf_counter()
        scenes = 0
        for batch, given in zip(batches, teacher_outputs):
            loss = distiller(batch, 0, teacher_outputs=given)["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scenes += int(batch.num_graphs)
        _sync(device)
        out[f"distill_{name}_scenes_per_s"] = scenes / (time.perf_counter() - start)
    return out


@torch.no_grad()
def inference(backbone: str, dataset: Any, device: torch.device, repeats: int) -> dict[str, float]:
    """Median latency at batch 1 and 32, and the bf16 autocast difference."""
    from fokd_pyg.nn.registry import build_backbone

    model = build_backbone(backbone, "map").to(device).eval()
    one = _batches(dataset, 1, 1, device)[0]
    many = _batches(dataset, 32, 1, device)[0]
    out = {
        "eval_b1_ms": 1e3 * _timed(lambda: model(one), device, repeats),
        "eval_b32_ms": 1e3 * _timed(lambda: model(many), device, repeats),
    }
    reference = model(many)["loc"].float()
    with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
        low = model(many)["loc"].float()
        out["eval_b32_bf16_ms"] = 1e3 * _timed(lambda: model(many), device, repeats)
    out["bf16_max_abs_diff_m"] = float((low - reference).abs().max())
    out["bf16_finite"] = bool(torch.isfinite(low).all())
    return out


def one_process_ddp(backbone: str, batches: list[Any], device: torch.device) -> dict[str, Any]:
    """Scenes/s of training steps through ``DistributedDataParallel`` in a one-process
    group (``nccl`` on CUDA, ``gloo`` on the CPU), as ``torchrun`` runs the loop."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    from fokd_pyg.nn.registry import build_backbone

    backend = "nccl" if device.type == "cuda" else "gloo"
    store = dist.TCPStore("127.0.0.1", 0, 1, is_master=True)  # port 0: a free one
    dist.init_process_group(backend, store=store, rank=0, world_size=1)
    try:
        objective = PredictionObjective(build_backbone(backbone, "map").to(device)).train()
        ids = [device.index or 0] if device.type == "cuda" else None
        wrapped = DistributedDataParallel(objective, device_ids=ids, find_unused_parameters=True)
        optimizer, _ = build_optimizer(objective, 5e-3)
        _sync(device)
        start = time.perf_counter()
        scenes = 0
        for batch in batches:
            loss = wrapped(batch)["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scenes += int(batch.num_graphs)
        _sync(device)
        seconds = time.perf_counter() - start
    finally:
        dist.destroy_process_group()
    return {"ddp_backend": backend, "ddp_scenes_per_s": scenes / seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="av1-mini:train")
    parser.add_argument("--steps", type=int, default=20, help="training batches of 32")
    parser.add_argument("--repeats", type=int, default=20, help="latency repeats")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument(
        "--out", type=Path, default=None, help=f"results file (default on CUDA: {RESULTS})"
    )
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: CUDA is not available (use --device cpu for a smoke run)")
    device = torch.device(args.device)
    dataset = load_dataset(args.data, TrainConfig(cache_dir=args.cache_dir), progress=False)
    batches = _batches(dataset, 32, args.steps, device)
    result: dict[str, Any] = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "backbone": args.backbone,
        "data": args.data,
        "steps": len(batches),
    }
    for part, fn in (
        ("training", lambda: training_slice(args.backbone, batches, device)),
        ("distillation", lambda: distill_steps(args.backbone, batches, device)),
        ("inference", lambda: inference(args.backbone, dataset, device, args.repeats)),
        ("ddp", lambda: one_process_ddp(args.backbone, batches, device)),
    ):
        try:
            result.update(fn())
        except Exception as exc:  # report every part, even when one breaks
            result[f"{part}_error"] = f"{type(exc).__name__}: {exc}"
        print(f"{part}: " + json.dumps({k: v for k, v in result.items() if k not in ("torch",)}))
    out = args.out or (RESULTS if device.type == "cuda" else None)
    if out is not None:
        write_json(out, result)
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
