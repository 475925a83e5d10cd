"""Shared fixtures of the LaneGCN tests: one thread, lane scenes, the official code."""

from __future__ import annotations

import fractions
import math
import os
import subprocess
import sys
import types
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from fokd_pyg.graph import build_graph
from fokd_pyg.nn.lanegcn import LaneGCN
from fokd_pyg.scene import Scene

T_OBS, T_FUT = 20, 30
#: The official commit the parity tests were written against.
OFFICIAL_COMMIT = "82e1bcc"
OFFICIAL_FILES = ("lanegcn.py", "layers.py", "data.py", "utils.py")
DEFAULT_GIT_DIR = "/work/.mirror/uber-research+LaneGCN/repo"


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Tiny graphs run fastest on one thread (and do not fight other jobs for the cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def lane_scene(
    seed: int,
    num_agents: int = 5,
    num_lanes: int = 3,
    lane_len: int = 40,
    sid: str | None = None,
    edges: bool = True,
    gone_agent: bool = False,
) -> Scene:
    """Parallel straight lanes (2 m segments, 3.5 m apart) plus a turning lane after the
    end of lane 0; successor / predecessor edges along and between lanes, left / right
    between neighbours (none with ``edges=False``). Agents drive along the lanes, one
    far off them; agent 2 starts late, agent 3 has a gap, and with ``gone_agent`` the
    last one is missing at the current step."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(-math.pi, math.pi)
    d, n = np.array([math.cos(ang), math.sin(ang)]), np.array([-math.sin(ang), math.cos(ang)])
    base = rng.uniform(-10, 10, 2)
    starts, vectors, ids = [], [], []
    for i in range(num_lanes):
        for k in range(lane_len):
            starts.append(base + (2.0 * k - lane_len) * d + 3.5 * i * n)
            vectors.append(2.0 * d + rng.normal(0, 0.05, 2))
            ids.append(i)
    turn_first = len(starts)
    point, heading = base + lane_len * d, ang
    for _ in range(10):
        heading += 0.15
        vec = 2.0 * np.array([math.cos(heading), math.sin(heading)])
        starts.append(point.copy())
        vectors.append(vec)
        ids.append(num_lanes)
        point = point + vec
    num = len(starts)
    succ = [
        (i * lane_len + k, i * lane_len + k + 1)
        for i in range(num_lanes)
        for k in range(lane_len - 1)
    ]
    succ += [(j, j + 1) for j in range(turn_first, num - 1)]
    succ.append((lane_len - 1, turn_first))
    left = [
        (i * lane_len + k, (i + 1) * lane_len + k)
        for i in range(num_lanes - 1)
        for k in range(lane_len)
    ]
    lane_edges: dict[str, np.ndarray] = {}
    if edges:
        s = np.array(succ, np.int64).T
        lft = np.array(left, np.int64).T
        lane_edges = {
            "successor": s,
            "predecessor": s[::-1].copy(),
            "left": lft,
            "right": lft[::-1].copy(),
        }

    t = T_OBS + T_FUT
    pos = np.zeros((num_agents, t, 2))
    for a in range(num_agents):
        lane = rng.integers(0, num_lanes)
        start = base + rng.uniform(-30, -10) * d + 3.5 * lane * n + rng.normal(0, 0.3, 2)
        if a == num_agents - 1:
            start = start + 25.0 * n  # off every lane
        speed = rng.uniform(0.6, 1.4)
        turn = rng.normal(0, 0.003)
        angles = ang + turn * np.arange(t) + rng.normal(0, 0.02, t)
        pos[a] = start + np.cumsum(speed * np.stack([np.cos(angles), np.sin(angles)], -1), 0)
    valid = np.ones((num_agents, t), bool)
    if num_agents >= 4:
        valid[2, :6] = False
        valid[3, 8:11] = False
    if gone_agent:
        valid[num_agents - 1, T_OBS - 1 :] = False
    return Scene(
        scene_id=sid or f"lanes{seed}",
        positions=pos.astype(np.float32),
        valid=valid,
        agent_type=np.zeros(num_agents, np.int64),
        focal=0,
        historical_steps=T_OBS,
        av=1 if num_agents > 1 else None,
        lane_start=np.array(starts, np.float32),
        lane_vector=np.array(vectors, np.float32),
        lane_id=np.array(ids, np.int64),
        is_intersection=rng.random(num) < 0.3,
        turn_direction=rng.integers(0, 3, num).astype(np.int64),
        traffic_control=rng.random(num) < 0.3,
        lane_edges=lane_edges,
    )


def batch_of(scenes: list[Scene], **graph_kwargs: object):
    """One collated batch of the scenes' graphs."""
    graphs = [build_graph(s, **graph_kwargs) for s in scenes]  # type: ignore[arg-type]
    return next(iter(DataLoader(graphs, batch_size=len(graphs))))


def seeded_model(input: str = "map", seed: int = 0, **kwargs: object) -> LaneGCN:
    """An eval-mode LaneGCN with the weights of ``torch.manual_seed(seed)``, its norms'
    affine parameters randomised too (so that they matter in comparisons)."""
    torch.manual_seed(seed)
    model = LaneGCN(input, **kwargs).eval()  # type: ignore[arg-type]
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.GroupNorm):
                module.weight.uniform_(0.5, 1.5)
                module.bias.normal_(0.0, 0.2)
    return model


@pytest.fixture
def make_scene() -> Callable[..., Scene]:
    """:func:`lane_scene`."""
    return lane_scene


@pytest.fixture
def make_batch() -> Callable[..., object]:
    """:func:`batch_of`."""
    return batch_of


@pytest.fixture
def make_model() -> Callable[..., LaneGCN]:
    """:func:`seeded_model`."""
    return seeded_model


# --- the official code ------------------------------------------------------------------
def _official_dir(tmp: Path) -> tuple[Path | None, str]:
    """A folder with the official sources, or None and why not."""
    src = os.environ.get("LANEGCN_SRC")
    if src:
        if all((Path(src) / f).is_file() for f in OFFICIAL_FILES):
            return Path(src), ""
        return None, f"LANEGCN_SRC={src} lacks one of {OFFICIAL_FILES}"
    git_dir = os.environ.get("LANEGCN_GIT", DEFAULT_GIT_DIR)
    if not Path(git_dir).is_dir():
        return None, f"no git directory {git_dir}"
    for name in OFFICIAL_FILES:
        try:
            text = subprocess.run(
                ["git", "--git-dir", git_dir, "show", f"{OFFICIAL_COMMIT}:{name}"],
                check=True,
                capture_output=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError) as err:
            return None, f"cannot read {name} at {OFFICIAL_COMMIT} from {git_dir}: {err}"
        (tmp / name).write_bytes(text)
    return tmp, ""


def _stub(name: str, **attrs: object) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


@pytest.fixture(scope="session")
def official(tmp_path_factory: pytest.TempPathFactory) -> types.SimpleNamespace:
    """The official code (commit 82e1bcc): ``Net``, ``Loss``, ``config`` of ``lanegcn.py``
    and ``ArgoDataset``, ``collate_fn``, ``dilated_nbrs`` of ``data.py``, imported with the
    minimal patches it needs on Python 3.11 / torch 2.13 / numpy 2 (the skip message says
    where the code is looked for):

    * ``fractions.gcd`` (removed in Python 3.9) -> ``math.gcd``;
    * ``np.bool`` (removed in numpy 1.24, back in numpy 2; used by ``data.py``) ->
      ``bool`` where it is missing;
    * stub modules for the imports only the data pipeline and the training script use
      (``cv2``, ``argoverse``, ``skimage.transform``);
    * ``lanegcn.gpu`` (which calls ``.cuda()``) -> the identity, to run on the CPU.
    """
    folder, why = _official_dir(tmp_path_factory.mktemp("lanegcn_official"))
    if folder is None:
        pytest.skip(
            f"official LaneGCN code not found ({why}): set LANEGCN_SRC to a folder with "
            f"{', '.join(OFFICIAL_FILES)} of github.com/uber-research/LaneGCN at "
            f"{OFFICIAL_COMMIT}, or LANEGCN_GIT to a clone's git directory (default "
            f"{DEFAULT_GIT_DIR}, where the fetch tool puts it); it is never committed here"
        )
    names = ("lanegcn", "layers", "data", "utils")
    stubs = {
        "cv2": _stub("cv2"),
        "argoverse": _stub("argoverse"),
        "argoverse.data_loading": _stub("argoverse.data_loading"),
        "argoverse.data_loading.argoverse_forecasting_loader": _stub(
            "x", ArgoverseForecastingLoader=object
        ),
        "argoverse.map_representation": _stub("argoverse.map_representation"),
        "argoverse.map_representation.map_api": _stub("x", ArgoverseMap=object),
        "skimage": _stub("skimage"),
        "skimage.transform": _stub("skimage.transform", rotate=None),
    }
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fractions, "gcd", math.gcd, raising=False)
        if not hasattr(np, "bool"):
            mp.setattr(np, "bool", bool, raising=False)
        for key, module in stubs.items():
            mp.setitem(sys.modules, key, module)
        for key in names:
            if key in sys.modules:
                mp.delitem(sys.modules, key)
        mp.syspath_prepend(str(folder))
        import data  # type: ignore[import-not-found]
        import lanegcn  # type: ignore[import-not-found]

        for key in names:  # the modules stay alive through lanegcn's references
            sys.modules.pop(key, None)
    lanegcn.gpu = lambda x: x
    return types.SimpleNamespace(
        Net=lanegcn.Net,
        Loss=lanegcn.Loss,
        config=lanegcn.config,
        ArgoDataset=data.ArgoDataset,
        collate_fn=data.collate_fn,
        dilated_nbrs=data.dilated_nbrs,
    )
