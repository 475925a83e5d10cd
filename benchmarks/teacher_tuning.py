"""Teacher settings on a tuning split: does the map teacher learn to use the map?

A map-based teacher is only worth distilling if it reads the map. This trains one
teacher per setting (``--settings``: ``;``-separated, each ``lr=...,warmup=...``) on the
training part of a split of the training scenes and evaluates it on the tuning part,
twice: as trained, and with its lane nodes removed, and with them every lane edge (it
then sees no map). ``map reliance`` = minFDE_6 without the lanes - minFDE_6 with them: near 0
for a teacher that ignores the map. The validation split is never read, so a setting
chosen here does not overstate itself on it.

    python benchmarks/teacher_tuning.py --data "av1-mini:train[:3052]" \\
        --tune-data "av1-mini:train[3052:]" --epochs 8 --jobs 2 \\
        --settings "lr=5e-3;lr=2e-3;lr=5e-3,warmup=1"

Runs go to ``runs/teacher_tuning/<setting>`` (finished ones are reused, interrupted ones
resume); the results to ``benchmarks/results/teacher_tuning_<tag>.json``, rewritten after
every finished setting. A setting the file already holds for the same checkpoint (its
SHA-1) and the same data is not evaluated again (the goal search makes a DenseTNT
evaluation take many minutes), and the file keeps the settings this invocation does not
name. ``train_seconds`` is the sum of the run's logged epoch times, so that a resumed run
counts only its training.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
from results_file import write_json
from torch_geometric.loader import DataLoader

from fokd_pyg.evaluate import focal_predictions
from fokd_pyg.files import file_digest
from fokd_pyg.metrics import ForecastMetrics
from fokd_pyg.training.checkpoint import load_checkpoint, load_trained
from fokd_pyg.training.setup import load_dataset

RESULTS = Path(__file__).parent / "results"
KEYS = {"lr": float, "warmup": float, "epochs": int}


def parse_setting(text: str) -> dict[str, Any]:
    """``"lr=5e-3,warmup=1"`` -> ``{"lr": 0.005, "warmup": 1.0}``."""
    setting: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, _, value = item.partition("=")
        if key not in KEYS:
            raise SystemExit(f"--settings: unknown key {key!r} in {text!r}; keys: {list(KEYS)}")
        setting[key] = KEYS[key](value)
    return setting


def run_name(setting: dict[str, Any]) -> str:
    return "_".join(f"{k}{v:g}" for k, v in sorted(setting.items()))


def previous_settings(path: Path, results: dict[str, Any]) -> dict[str, Any]:
    """The settings of the results file at ``path`` when it describes the same tuning
    (data, tuning data, epochs, seed), else none."""
    if not path.exists():
        return {}
    old = json.loads(path.read_text())
    same = all(old.get(k) == results[k] for k in ("data", "tune_data", "epochs", "seed"))
    return dict(old.get("settings", {})) if same else {}


def finished(out: Path, epochs: int) -> bool:
    last = out / "last.pt"
    return last.exists() and load_checkpoint(last)["epoch"] + 1 >= epochs


def train_command(args: argparse.Namespace, setting: dict[str, Any], out: Path) -> list[str]:
    command = [
        sys.executable, "-m", "fokd_pyg.cli", "train", "--backbone", args.backbone,
        "--input", "map", "--data", args.data, "--epochs", str(setting.get("epochs", args.epochs)),
        "--lr", str(setting.get("lr", 5e-3)), "--warmup-epochs", str(setting.get("warmup", 0.0)),
        "--seed", str(args.seed), "--threads", "1", "--out", str(out), "--quiet",
        "--cache-dir", args.cache_dir,
    ]  # fmt: skip
    if (out / "last.pt").exists():
        command.append("--resume")
    return command


def without_lanes(batch: Any) -> Any:
    """``batch`` with no lane nodes and so no lane edge of any type: every map model
    (HiVT's agent-map layer, LaneGCN's map net, DenseTNT's lanes and goals) sees no map."""
    blind = batch.subgraph({"lane": torch.zeros(0, dtype=torch.long)})
    if "ptr" in blind["lane"]:  # per-scene offsets of the lanes that are gone
        blind["lane"].ptr = torch.zeros_like(blind["lane"].ptr)
    return blind


@torch.no_grad()
def map_reliance(path: Path, spec: str, cache_dir: str) -> dict[str, Any]:
    """Metrics of the teacher at ``path`` on ``spec`` with and without its lanes."""
    model, config = load_trained(path)
    config.cache_dir = cache_dir
    dataset = load_dataset(spec, config, progress=False, label="tune_data")
    with_map, without = ForecastMetrics(k=6), ForecastMetrics(k=6)
    for batch in DataLoader(dataset, batch_size=32):
        with_map.update(*focal_predictions(batch, model(batch)))
        blind = without_lanes(batch)
        without.update(*focal_predictions(blind, model(blind)))
    full, none = with_map.compute(), without.compute()
    return {
        "with_map": full,
        "without_map": none,
        "map_reliance_minFDE_6": none["minFDE_6"] - full["minFDE_6"],
        "map_reliance_MR_6": none["MR_6"] - full["MR_6"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backbone", default="hivt-64")
    parser.add_argument("--data", default="av1-mini:train[:3052]")
    parser.add_argument("--tune-data", default="av1-mini:train[3052:]")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--settings", default="lr=5e-3;lr=2e-3;lr=5e-3,warmup=1")
    parser.add_argument("--jobs", type=int, default=2, help="runs at once, one thread each")
    parser.add_argument("--cache-dir", default=".cache/fokd")
    parser.add_argument("--runs", type=Path, default=Path("runs/teacher_tuning"))
    parser.add_argument("--tag", default=None)
    args = parser.parse_args()
    settings = [parse_setting(s) for s in args.settings.split(";") if s.strip()]
    tag = args.tag or f"{args.backbone}_seed{args.seed}_{args.epochs}ep"
    out_file = RESULTS / f"teacher_tuning_{tag}.json"
    torch.set_num_threads(1)
    results: dict[str, Any] = {
        "command": " ".join(sys.argv),
        "data": args.data,
        "tune_data": args.tune_data,
        "epochs": args.epochs,
        "seed": args.seed,
    }
    results["settings"] = previous_settings(out_file, results)
    pending = list(settings)
    running: dict[str, tuple[subprocess.Popen[bytes], dict[str, Any]]] = {}

    def record(name: str, setting: dict[str, Any]) -> None:
        out = args.runs / tag / name
        digest = file_digest(out / "last.pt")
        entry = results["settings"].get(name, {})
        if entry.get("checkpoint_sha1") != digest:
            entry = map_reliance(out / "last.pt", args.tune_data, args.cache_dir)
        log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
        seconds = sum(float(row.get("seconds", 0.0)) for row in log)
        entry.update(setting=setting, train_seconds=seconds, train_log=log)
        entry["checkpoint_sha1"] = digest
        results["settings"][name] = entry
        write_json(out_file, results)
        print(
            f"{name}: minFDE_6 {entry['with_map']['minFDE_6']:.3f} with the map, "
            f"{entry['without_map']['minFDE_6']:.3f} without "
            f"(reliance {entry['map_reliance_minFDE_6']:+.3f} m)",
            flush=True,
        )

    while pending or running:
        while pending and len(running) < args.jobs:
            setting = pending.pop(0)
            name = run_name(setting)
            out = args.runs / tag / name
            if finished(out, setting.get("epochs", args.epochs)):
                record(name, setting)
                continue
            out.parent.mkdir(parents=True, exist_ok=True)
            process = subprocess.Popen(train_command(args, setting, out))
            running[name] = (process, setting)
        for name, (process, setting) in list(running.items()):
            if process.poll() is not None:
                del running[name]
                if process.returncode != 0:
                    raise SystemExit(f"{name}: training failed (exit {process.returncode})")
                record(name, setting)
        time.sleep(5)
    print(f"wrote {out_file}")


if __name__ == "__main__":
    main()
