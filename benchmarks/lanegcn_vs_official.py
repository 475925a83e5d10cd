"""The library's LaneGCN teacher against the official LaneGCN code: training steps, same run.

Times one training step (forward, loss, backward, Adam step at the official lr 1e-3) of
the map-based :class:`~fokd_pyg.nn.lanegcn.LaneGCN` (its own loss,
``prediction_loss``) and of the official ``lanegcn.Net`` with its ``Loss``
(github.com/uber-research/LaneGCN at 82e1bcc), on the same Argoverse 1 mini train
scenes: each step on the next of ``--batches`` distinct batches, as a training loop sees
them. Both run in one process, interleaved step by step (official, ours, official, ...),
so that the changing load of a shared machine hits both alike; the ratio is the one to
read, absolute scenes/s are as loaded as ``os.getloadavg()`` (recorded) says.

The official input is built once per scene outside the timed region, as the official
code's preprocessing does: actor features by its own ``ArgoDataset.get_obj_feats`` on
the graph's scene-frame tracks (reference agent first), lane nodes from
:func:`~fokd_pyg.nn.lanegcn.lane_graph.lane_nodes`, dilations by its ``dilated_nbrs``,
targets from the graph (so both losses see the same agents and steps), batches by its
``collate_fn``. The library's graphs store its dilated relations, as a LaneGCN run
builds them (``LaneGCN.graph_options()``, outside the timed region like the official
preprocessing); its attention edges are built inside its forward, so they are timed on
its side. Before timing, the official
weights are loaded into the library's model and both are run on the first batch: the
largest output and loss differences are recorded (the same work, not just the same
size).

Scenes are the first of ``av1-mini:train`` that the official code treats as the library
does: every agent observed now lies in its 100 m box, and some lane node lies within
6 m of an actor (the official attention misindexes a batch with an edgeless scene).

    FOKD_DATA=../shared/data python benchmarks/lanegcn_vs_official.py
    python benchmarks/lanegcn_vs_official.py --batch-size 8 --threads 1,2 --repeats 6

The official code is read from ``$LANEGCN_SRC`` (a folder with its ``lanegcn.py``,
``layers.py``, ``data.py``, ``utils.py``) or the git directory ``$LANEGCN_GIT``
(default: the mirror at /work/.mirror/uber-research+LaneGCN/repo), never copied here.
Writes benchmarks/results/lanegcn_vs_official.json; the summaries of the runs it held
before go to its ``earlier`` list.
"""

from __future__ import annotations

import argparse
import datetime
import fractions
import importlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from results_file import commit_label, write_json
from torch import Tensor
from torch_geometric.loader import DataLoader

from fokd_pyg.data.registry import open_source
from fokd_pyg.graph import build_graph
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.nn.lanegcn import LaneGCN, lanegcn_loss, load_official_state_dict
from fokd_pyg.nn.lanegcn.lane_graph import lane_nodes

RESULTS = Path(__file__).parent / "results" / "lanegcn_vs_official.json"
OFFICIAL_COMMIT = "82e1bcc"
OFFICIAL_FILES = ("lanegcn.py", "layers.py", "data.py", "utils.py")
DEFAULT_GIT_DIR = "/work/.mirror/uber-research+LaneGCN/repo"
T_OBS = 20


# --- the official code --------------------------------------------------------------------
def official_sources(folder: Path) -> Path:
    """A folder with the official sources: ``$LANEGCN_SRC``, else written into ``folder``
    from the git directory ``$LANEGCN_GIT`` at :data:`OFFICIAL_COMMIT`."""
    src = os.environ.get("LANEGCN_SRC")
    if src:
        if not all((Path(src) / f).is_file() for f in OFFICIAL_FILES):
            raise SystemExit(f"LANEGCN_SRC={src} lacks one of {OFFICIAL_FILES}")
        return Path(src)
    git_dir = os.environ.get("LANEGCN_GIT", DEFAULT_GIT_DIR)
    for name in OFFICIAL_FILES:
        try:
            text = subprocess.run(
                ["git", "--git-dir", git_dir, "show", f"{OFFICIAL_COMMIT}:{name}"],
                check=True,
                capture_output=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError) as err:
            raise SystemExit(
                f"cannot read {name} of github.com/uber-research/LaneGCN at {OFFICIAL_COMMIT} "
                f"from {git_dir} ({err}): set LANEGCN_SRC or LANEGCN_GIT"
            ) from err
        (folder / name).write_bytes(text)
    return folder


def import_official(folder: Path) -> types.SimpleNamespace:
    """``Net``, ``Loss``, ``config``, ``ArgoDataset``, ``collate_fn``, ``dilated_nbrs`` of
    the official code, with the patches it needs here: ``fractions.gcd`` (gone since
    Python 3.9) -> ``math.gcd``, ``np.bool`` -> ``bool`` where missing, stub modules for
    the imports only its data pipeline and scripts use, and ``gpu`` -> identity (CPU)."""
    if not hasattr(fractions, "gcd"):
        fractions.gcd = math.gcd  # type: ignore[attr-defined]
    if not hasattr(np, "bool"):
        np.bool = bool  # type: ignore[attr-defined]

    def stub(name: str, **attrs: object) -> types.ModuleType:
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        return module

    sys.modules.update(
        {
            "cv2": stub("cv2"),
            "argoverse": stub("argoverse"),
            "argoverse.data_loading": stub("argoverse.data_loading"),
            "argoverse.data_loading.argoverse_forecasting_loader": stub(
                "x", ArgoverseForecastingLoader=object
            ),
            "argoverse.map_representation": stub("argoverse.map_representation"),
            "argoverse.map_representation.map_api": stub("x", ArgoverseMap=object),
            "skimage": stub("skimage"),
            "skimage.transform": stub("skimage.transform", rotate=None),
        }
    )
    sys.path.insert(0, str(folder))
    try:
        data, lanegcn = importlib.import_module("data"), importlib.import_module("lanegcn")
    finally:
        sys.path.remove(str(folder))
    lanegcn.gpu = lambda x: x
    return types.SimpleNamespace(
        Net=lanegcn.Net,
        Loss=lanegcn.Loss,
        config=lanegcn.config,
        ArgoDataset=data.ArgoDataset,
        collate_fn=data.collate_fn,
        dilated_nbrs=data.dilated_nbrs,
    )


# --- scenes and their official form -----------------------------------------------------
def accepted(graph: Any, radius: float = 6.0) -> bool:
    """Whether the official code handles ``graph`` as the library does (module docstring)."""
    agent = graph["agent"]
    current = ~agent.padding_mask[:, T_OBS - 1]
    pos = agent.pos[current, T_OBS - 1]
    lanes = lane_nodes(graph).ctr
    if pos.shape[0] == 0 or lanes.shape[0] == 0 or graph["lane"].num_nodes < 2:
        return False
    ref = int(agent.is_av.nonzero()[0, 0]) if bool(agent.is_av.any()) else int(agent.focal_index)
    if not bool(current[ref]):
        return False
    # the official 100 m box is around the reference agent in its own frame: a 100 m disc
    # around it is inside that box whatever the rotation
    if bool(((pos - agent.pos[ref, T_OBS - 1]).norm(dim=-1) > 100.0).any()):
        return False
    return bool(torch.cdist(pos, lanes).min() <= radius)


def official_sample(official: types.SimpleNamespace, graph: Any) -> dict[str, Any]:
    """The official model's input and targets for one scene graph (module docstring)."""
    agent = graph["agent"]
    observed = ~agent.padding_mask[:, :T_OBS]
    ref = int(agent.is_av.nonzero()[0, 0]) if bool(agent.is_av.any()) else int(agent.focal_index)
    order = [ref] + [i for i in range(agent.num_nodes) if i != ref and bool(observed[i, T_OBS - 1])]
    trajs, steps = [], []
    for i in order:
        step = observed[i].nonzero().view(-1).numpy()
        trajs.append(agent.pos[i, step].numpy().astype(np.float64))
        steps.append(step.astype(np.int64))
    dataset = official.ArgoDataset.__new__(official.ArgoDataset)
    dataset.config, dataset.train = official.config, False
    data = dataset.get_obj_feats({"trajs": trajs, "steps": steps})
    if len(data["feats"]) != len(order):
        raise RuntimeError(f"{graph.scene_id}: the official code dropped an actor")
    index = torch.tensor(order)
    future = agent.pos[index, T_OBS - 1].unsqueeze(1) + agent.y[index]  # scene frame

    lanes = lane_nodes(graph)
    rot, orig = data["rot"], data["orig"]
    num = lanes.ctr.shape[0]
    succ = graph["lane", "successor", "lane"].edge_index.numpy()
    pre0 = {"u": succ[1].copy(), "v": succ[0].copy()}  # a node reads its predecessor
    suc0 = {"u": succ[0].copy(), "v": succ[1].copy()}
    lane_graph: dict[str, Any] = {
        "num_nodes": num,
        "ctrs": ((lanes.ctr.numpy() - orig) @ rot.T).astype(np.float32),
        "feats": (lanes.feat.numpy() @ rot.T).astype(np.float32),
        "turn": lanes.meta[:, :2].numpy().copy(),
        "control": lanes.meta[:, 2].numpy().copy(),
        "intersect": lanes.meta[:, 3].numpy().copy(),
        "pre": [pre0, *official.dilated_nbrs(pre0, num, 6)],
        "suc": [suc0, *official.dilated_nbrs(suc0, num, 6)],
    }
    for rel in ("left", "right"):
        e = graph["lane", rel, "lane"].edge_index.numpy()
        lane_graph[rel] = {"u": e[0].copy(), "v": e[1].copy()}  # a node reads its neighbour
    return {
        "feats": data["feats"],
        "ctrs": data["ctrs"],
        "rot": rot,
        "orig": orig,
        "graph": lane_graph,
        "gt_preds": future.numpy().astype(np.float32),
        "has_preds": (~agent.padding_mask[index, T_OBS:]).numpy(),
        "order": order,
    }


def load_scenes(spec: str, wanted: int, batch_size: int) -> tuple[list[Any], int, dict[str, float]]:
    """The first ``wanted`` accepted graphs of ``spec`` in whole batches, how many scenes
    were read, and their mean sizes."""
    source = open_source(spec)
    graphs, read = [], 0
    while len(graphs) < wanted and read < len(source):
        graph = build_graph(source[read], **LaneGCN.graph_options())
        read += 1
        if accepted(graph):
            graphs.append(graph)
    graphs = graphs[: len(graphs) // batch_size * batch_size]
    if not graphs:
        raise SystemExit(f"{spec}: no accepted scene among the first {read}")
    sizes = {
        "agents": statistics.mean(g["agent"].num_nodes for g in graphs),
        "lane_nodes": statistics.mean(g["lane"].num_nodes for g in graphs),
        "lane_successor_edges": statistics.mean(
            g["lane", "successor", "lane"].edge_index.shape[1] for g in graphs
        ),
    }
    return graphs, read, sizes


# --- the two workloads --------------------------------------------------------------------
def official_loss(official: types.SimpleNamespace) -> Callable[[Any, Any], dict]:
    """The official ``Loss`` (its config), as ``(net, batch) -> loss dict``."""
    loss = official.Loss(official.config)

    def run(net: Any, batch: dict[str, Any]) -> dict:
        return loss(net(batch), batch)

    return run


def compare(
    net: Any, model: LaneGCN, official: types.SimpleNamespace, batch: dict, ours: Any
) -> dict[str, float]:
    """Largest differences of outputs (scene frame, m; scores) and of LaneGCN's loss
    between the official net and the library's model with its weights, on one batch."""
    net.eval()
    model.eval()
    with torch.no_grad():
        ref = net(batch)
        out = model(ours)
        ref_loss = official.Loss(official.config)(ref, batch)
        loss = model.prediction_loss(out, ours)
    agent = ours["agent"]
    reg = from_agent_frame(out["loc"].flatten(1, 2), agent.heading).view(out["loc"].shape)
    reg = reg + agent.pos[:, T_OBS - 1].view(-1, 1, 1, 2)
    starts = agent.ptr[:-1]  # first agent of every scene of the batch
    reg_err, cls_err = 0.0, 0.0
    for b, order in enumerate(batch["order"]):
        rows = starts[b] + torch.tensor(order)
        reg_err = max(reg_err, float((reg[rows] - ref["reg"][b]).abs().max()))
        cls_err = max(cls_err, float((out["pi"][rows] - ref["cls"][b]).abs().max()))
    # LaneGCN's loss of our outputs in the official frame (the scene frame): the
    # smooth-L1 is not rotation invariant, and the library trains in each agent's frame
    future = agent.pos[:, T_OBS - 1].unsqueeze(1) + agent.y
    scene_frame = lanegcn_loss(reg, out["pi"], future, ~agent.padding_mask[:, T_OBS:])
    return {
        "max_abs_reg_difference_m": reg_err,
        "max_abs_cls_difference": cls_err,
        "loss_official": float(ref_loss["loss"]),
        "loss_ours_scene_frame": float(scene_frame["loss"]),
        "margins_and_steps_official": [int(ref_loss["num_cls"]), int(ref_loss["num_reg"])],
        "margins_and_steps_ours": [int(scene_frame["num_cls"]), int(scene_frame["num_reg"])],
        "loss_ours_agent_frames": float(loss["loss"]),
    }


def make_step(
    module: torch.nn.Module, loss: Callable[[Any], Tensor], batches: list
) -> Callable[[int], None]:
    """``step(i)``: one Adam step (lr 1e-3, the official optimiser) of ``module`` on
    ``batches[i % len(batches)]``."""
    optimizer = torch.optim.Adam([p for p in module.parameters() if p.requires_grad], lr=1e-3)

    def step(i: int) -> None:
        value = loss(batches[i % len(batches)])
        optimizer.zero_grad(set_to_none=True)
        value.backward()
        optimizer.step()

    return step


def interleaved(
    steps: dict[str, Callable[[int], None]], repeats: int, warmup: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Wall and CPU (this process) seconds of every call of each step, called in turn
    round by round (``warmup`` untimed rounds first): a change of load hits both alike.
    CPU time counts what the step computed, not the time other jobs held the cores."""
    for i in range(warmup):
        for step in steps.values():
            step(i)
    times: dict[str, list[float]] = {name: [] for name in steps}
    cpu: dict[str, list[float]] = {name: [] for name in steps}
    for i in range(repeats):
        for name, step in steps.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            step(warmup + i)
            times[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return times, cpu


def matmul_gflops(repeats: int = 10) -> float:
    """Median fp32 GFLOP/s of a 1024 x 1024 matmul (the machine's state now)."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * 1024**3 / statistics.median(times) / 1e9


def profile_ours(step: Callable[[int], None], path: Path, rows: int = 25) -> str:
    """A ``torch.profiler`` table (self CPU time) of one step of ours."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step(0)
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)
    path.write_text(table)
    return table


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """The gist of one result file: when, what, and per thread count the ratios."""
    return {key: result[key] for key in ("date", "commit", "command") if key in result} | {
        "runs": [
            {
                "threads": run["threads"],
                "speedup": run["speedup"],
                "speedup_cpu_time": run.get("speedup_cpu_time"),
                "scenes_per_s": run["scenes_per_s"],
                "loadavg_before": run["loadavg_before"],
            }
            for run in result.get("runs", [])
        ]
    }


def with_history(result: dict[str, Any], previous: dict[str, Any] | None) -> dict[str, Any]:
    """``result`` with ``earlier``: the summaries of the runs the file held before, so
    that a rerun on a loaded machine adds to the record rather than replacing it."""
    if previous is None:
        return result
    return {**result, "earlier": [*previous.get("earlier", []), summary(previous)]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="av1-mini:train")
    parser.add_argument(
        "--batch-size", type=int, default=32, help="scenes per step (official config: 32)"
    )
    parser.add_argument("--batches", type=int, default=3, help="distinct batches")
    parser.add_argument("--threads", default="1,2", help="thread counts, comma-separated")
    parser.add_argument("--repeats", type=int, default=4, help="timed steps of each per thread")
    parser.add_argument("--warmup", type=int, default=1, help="untimed rounds per thread")
    parser.add_argument("--profile", type=Path, default=None, help="write a profile of ours")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    started = datetime.datetime.now(datetime.timezone.utc)
    load_start = os.getloadavg()

    with tempfile.TemporaryDirectory() as tmp:
        official = import_official(official_sources(Path(tmp)))
    torch.set_num_threads(1)
    graphs, read, sizes = load_scenes(args.data, args.batch_size * args.batches, args.batch_size)
    chunks = [graphs[i : i + args.batch_size] for i in range(0, len(graphs), args.batch_size)]
    theirs = [official.collate_fn([official_sample(official, g) for g in c]) for c in chunks]
    ours = [next(iter(DataLoader(c, batch_size=len(c)))) for c in chunks]
    print(
        f"{len(graphs)} scenes of {args.data} (the first {read}, {read - len(graphs)} not "
        f"accepted), {len(chunks)} batches of {args.batch_size}: {sizes['agents']:.1f} agents, "
        f"{sizes['lane_nodes']:.0f} lane nodes per scene",
        flush=True,
    )

    torch.manual_seed(0)
    net = official.Net(official.config)
    model = LaneGCN()
    load_official_state_dict(model, net.state_dict())
    parity = compare(net, model, official, theirs[0], ours[0])
    print(
        "same weights, first batch: outputs differ by at most "
        f"{parity['max_abs_reg_difference_m']:.1e} m and {parity['max_abs_cls_difference']:.1e} "
        f"(scores); LaneGCN loss official {parity['loss_official']:.5f} (margins, steps "
        f"{parity['margins_and_steps_official']}), ours in the same "
        f"frame {parity['loss_ours_scene_frame']:.5f} ({parity['margins_and_steps_ours']}; "
        f"in the agents' frames "
        f"{parity['loss_ours_agent_frames']:.5f})",
        flush=True,
    )
    net.train()
    model.train()
    run_official = official_loss(official)
    steps = {
        "official": make_step(net, lambda b: run_official(net, b)["loss"], theirs),
        "ours": make_step(model, lambda b: model.prediction_loss(model(b), b)["loss"], ours),
    }
    runs = []
    for threads in [int(t) for t in args.threads.split(",") if t]:
        torch.set_num_threads(threads)
        load_before = os.getloadavg()
        gflops = matmul_gflops()
        times, cpu = interleaved(steps, args.repeats, args.warmup)
        med = {name: statistics.median(t) for name, t in times.items()}
        med_cpu = {name: statistics.median(t) for name, t in cpu.items()}
        pairs = [o / m for o, m in zip(times["official"], times["ours"], strict=True)]
        run = {
            "threads": threads,
            "matmul_gflops": gflops,
            "loadavg_before": list(load_before),
            "loadavg_after": list(os.getloadavg()),
            "step_s": times,
            "median_step_s": med,
            "scenes_per_s": {n: args.batch_size / s for n, s in med.items()},
            "speedup": med["official"] / med["ours"],
            "speedup_per_round": pairs,
            "cpu_s": cpu,
            "median_cpu_s": med_cpu,
            "speedup_cpu_time": med_cpu["official"] / med_cpu["ours"],
        }
        runs.append(run)
        print(
            f"{threads} thread(s), load {load_before[0]:.1f}: official "
            f"{run['scenes_per_s']['official']:.2f} scenes/s, ours "
            f"{run['scenes_per_s']['ours']:.2f} scenes/s -> ours {run['speedup']:.2f}x "
            f"(rounds {min(pairs):.2f}-{max(pairs):.2f}x; CPU time "
            f"{run['speedup_cpu_time']:.2f}x); matmul {gflops:.0f} GFLOP/s",
            flush=True,
        )
    profile_table = None
    if args.profile is not None:
        torch.set_num_threads(1)
        profile_table = profile_ours(steps["ours"], args.profile)
        print(profile_table)

    result = {
        "what": "training step (forward, loss, backward, Adam lr 1e-3) of the library's "
        "LaneGCN teacher (its prediction_loss) against the official lanegcn.Net + Loss "
        f"(uber-research/LaneGCN {OFFICIAL_COMMIT}) on the same scenes, interleaved step "
        "by step in one process; speedup = official median step time / ours",
        "note": "the machine was shared with other jobs (see loadavg): absolute scenes/s "
        "are under load, the same-run ratio is what compares",
        "date": started.isoformat(timespec="seconds"),
        "commit": commit_label(("fokd_pyg/nn/lanegcn", "benchmarks/lanegcn_vs_official.py")),
        "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "machine": {
            "cpus": os.cpu_count(),
            "torch": torch.__version__,
            "cpu": platform.processor() or platform.machine(),
            "loadavg_start": list(load_start),
            "loadavg_end": list(os.getloadavg()),
        },
        "data": {
            "source": args.data,
            "scenes": len(graphs),
            "scenes_read": read,
            "batch_size": args.batch_size,
            "batches": len(chunks),
            **sizes,
        },
        "parity": parity,
        "runs": runs,
        "profile_ours": profile_table,
        "wall_s": (datetime.datetime.now(datetime.timezone.utc) - started).total_seconds(),
    }
    previous = json.loads(args.out.read_text()) if args.out.exists() else None
    result = with_history(result, previous)
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
