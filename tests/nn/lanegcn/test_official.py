"""fokd_pyg/nn/lanegcn/official.py, and parity with the official LaneGCN code.

The tests marked ``slow`` import the official code (``official`` fixture, conftest.py:
read at test time from ``$LANEGCN_SRC`` or the git directory the fetch tool wrote, never
committed) and skip, saying where they looked, when it is absent.
"""

from __future__ import annotations

import types
from collections.abc import Callable

import numpy as np
import pytest
import torch

from fokd_pyg.data.registry import open_source
from fokd_pyg.graph import build_graph
from fokd_pyg.nn.frames import from_agent_frame
from fokd_pyg.nn.lanegcn import LaneGCN, lanegcn_loss, load_official_state_dict
from fokd_pyg.nn.lanegcn.lane_graph import lane_nodes
from fokd_pyg.nn.lanegcn.official import local_to_official, official_to_local
from fokd_pyg.scene import Scene

T_OBS = 20


def _randomise(model: torch.nn.Module, seed: int) -> None:
    """Perturb every parameter, the norms' affine ones included."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() == 1 and "norm" in name or "bn" in name:
                p.copy_(
                    1.0 + 0.3 * torch.randn(p.shape, generator=gen)
                    if "weight" in name
                    else 0.2 * torch.randn(p.shape, generator=gen)
                )
            elif p.dim() == 1:
                p.add_(0.1 * torch.randn(p.shape, generator=gen))


# --- key mapping (no official code needed) ----------------------------------------------
def test_local_official_round_trip(make_model: Callable[..., LaneGCN]) -> None:
    source, target = make_model(seed=1), make_model(seed=2)
    official = local_to_official(source.state_dict())
    assert "map_net.fuse.pre5.3.weight" in official
    assert len(official) == 405
    ckpt = {"epoch": 36.0, "state_dict": {"module." + k: v for k, v in official.items()}}
    result = load_official_state_dict(target, ckpt)
    assert result.missing_keys == [] and result.unexpected_keys == []
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key


def test_rgcn_weight_is_the_transposed_linear_weight(make_model: Callable[..., LaneGCN]) -> None:
    model = make_model()
    official = local_to_official(model.state_dict())
    weight = model.state_dict()["m2m.layers.2.conv.weight"]  # [14, in, out]
    assert torch.equal(official["m2m.fuse.suc0.2.weight"], weight[1].t())
    assert torch.equal(official["m2m.fuse.right.2.weight"], weight[13].t())
    assert torch.equal(official["m2m.fuse.ctr.2.weight"], model.m2m.layers[2].conv.root.t())


def test_strict_loading_errors(make_model: Callable[..., LaneGCN]) -> None:
    official = local_to_official(make_model().state_dict())
    broken = dict(official)
    broken.pop("pred_net.cls.1.bias")
    with pytest.raises(RuntimeError, match=r"header\.goal\.score\.bias"):
        load_official_state_dict(make_model(), broken)
    broken = dict(official)
    broken.pop("map_net.fuse.suc3.1.weight")
    with pytest.raises(RuntimeError, match="suc3"):
        load_official_state_dict(make_model(), broken)
    with pytest.raises(RuntimeError, match="unexpected.*extra.weight"):
        load_official_state_dict(make_model(), {**official, "extra.weight": torch.zeros(1)})
    result = load_official_state_dict(make_model(), broken, strict=False)
    assert "map_net.conv.layers.1.conv.weight" in result.missing_keys


def test_mapless_student_skips_the_map_branch(make_model: Callable[..., LaneGCN]) -> None:
    teacher, student = make_model("map", seed=1), make_model("mapless", seed=2)
    result = load_official_state_dict(student, local_to_official(teacher.state_dict()))
    assert result.missing_keys == [] and result.unexpected_keys == []
    assert {k.split(".")[0] for k in result.skipped_keys} == {"map_net", "a2m", "m2m", "m2a"}
    assert torch.equal(student.a2a.layers[1].msg_out.weight, teacher.a2a.layers[1].msg_out.weight)


# --- the official code ------------------------------------------------------------------
@pytest.mark.slow
def test_official_state_dict_loads_strictly(official: types.SimpleNamespace) -> None:
    torch.manual_seed(0)
    net = official.Net(official.config)
    _randomise(net, 0)
    assert sum(p.numel() for p in net.parameters()) == 3_701_161
    model = LaneGCN()
    result = load_official_state_dict(model, net.state_dict())
    assert result.missing_keys == [] and result.unexpected_keys == []
    back = local_to_official(model.state_dict())
    ref = net.state_dict()
    assert set(back) == set(ref)
    for key, value in ref.items():
        assert torch.equal(back[key], value), key
    mapped, unknown, incomplete = official_to_local(ref)
    assert not unknown and not incomplete


def _official_sample(
    official: types.SimpleNamespace, graph, scene: Scene
) -> tuple[dict, list[int]]:
    """The official model's input for ``graph`` (one scene), and the order of its actors
    (graph agent indices): actor features from the official ``get_obj_feats`` on the
    graph's scene-frame tracks (reference agent first, as the official code needs), lane
    nodes from :func:`lane_nodes`, dilations from the official ``dilated_nbrs``."""
    agent = graph["agent"]
    observed = ~agent.padding_mask[:, :T_OBS]
    ref = int(agent.is_av.nonzero()[0, 0]) if bool(agent.is_av.any()) else int(agent.focal_index)
    # the official code keeps the actors observed now, within 100 m (x and y) of the origin
    current = agent.pos[:, T_OBS - 1]
    kept = observed[:, T_OBS - 1] & (current.abs() <= 100.0).all(-1)
    assert not (observed[:, T_OBS - 1] & ~kept).any()  # ours would attend to such actors
    order = [ref] + [i for i in range(agent.num_nodes) if i != ref and kept[i]]
    trajs, steps = [], []
    for i in order:
        step = observed[i].nonzero().view(-1).numpy()
        trajs.append(agent.pos[i, step].numpy().astype(np.float64))
        steps.append(step.astype(np.int64))
    dataset = official.ArgoDataset.__new__(official.ArgoDataset)
    dataset.config, dataset.train = official.config, False
    data = dataset.get_obj_feats({"trajs": trajs, "steps": steps})
    assert len(data["feats"]) == len(order)  # every actor kept

    lanes = lane_nodes(graph)
    rot, orig = data["rot"], data["orig"]
    ctrs = (lanes.ctr.numpy() - orig) @ rot.T
    feats = lanes.feat.numpy() @ rot.T
    num = ctrs.shape[0]
    succ = graph["lane", "successor", "lane"].edge_index.numpy()
    pre0 = {"u": succ[1].copy(), "v": succ[0].copy()}  # a node reads its predecessor
    suc0 = {"u": succ[0].copy(), "v": succ[1].copy()}
    lane_graph = {
        "num_nodes": num,
        "ctrs": ctrs.astype(np.float32),
        "feats": feats.astype(np.float32),
        "turn": lanes.meta[:, :2].numpy().copy(),
        "control": lanes.meta[:, 2].numpy().copy(),
        "intersect": lanes.meta[:, 3].numpy().copy(),
        "pre": [pre0, *official.dilated_nbrs(pre0, num, 6)],
        "suc": [suc0, *official.dilated_nbrs(suc0, num, 6)],
    }
    for rel in ("left", "right"):
        e = graph["lane", rel, "lane"].edge_index.numpy()
        lane_graph[rel] = {"u": e[0].copy(), "v": e[1].copy()}  # a node reads its neighbour
    assert len(lane_graph["pre"][-1]["u"]) > 0  # else the official map net returns nothing
    sample = {
        "feats": data["feats"],
        "ctrs": data["ctrs"],
        "rot": rot,
        "orig": orig,
        "graph": lane_graph,
    }
    return official.collate_fn([sample]), order


def _av1_mini_scenes(official: types.SimpleNamespace, count: int = 2) -> list[Scene] | None:
    """The first ``count`` Argoverse 1 mini val scenes (lane graph rebuilt) that the
    official code takes as ours does: every actor observed now within its 100 m box, and
    a successor path of 32 steps (without one the official map net returns no node).
    None without the file."""
    try:
        source = open_source("av1-mini:val", lane_edges=True)
        len(source)
    except FileNotFoundError:
        return None
    out: list[Scene] = []
    for i in range(min(len(source), 200)):
        scene = source[i]
        try:
            _official_sample(official, build_graph(scene), scene)
        except AssertionError:
            continue
        out.append(scene)
        if len(out) == count:
            break
    return out


def _parity_scenes(
    official: types.SimpleNamespace, make_scene: Callable[..., Scene]
) -> list[Scene]:
    synthetic = open_source("synthetic:scenes=1")
    real = _av1_mini_scenes(official)
    assert real is None or len(real) == 2, "Argoverse 1 mini gave no two parity scenes"
    return [make_scene(0), make_scene(1, num_agents=8), synthetic[0], *(real or [])]


@pytest.mark.slow
def test_parity_with_the_official_net(
    official: types.SimpleNamespace, make_scene: Callable[..., Scene]
) -> None:
    torch.manual_seed(0)
    net = official.Net(official.config).eval()
    _randomise(net, 1)
    model = LaneGCN().eval()
    load_official_state_dict(model, net.state_dict())
    for scene in _parity_scenes(official, make_scene):
        graph = build_graph(scene)
        batch, order = _official_sample(official, graph, scene)
        with torch.no_grad():
            ref = net(batch)
            out = model(graph)
        agent = graph["agent"]
        reg = from_agent_frame(out["loc"].flatten(1, 2), agent.heading).view(out["loc"].shape)
        reg = reg + agent.pos[:, T_OBS - 1].view(-1, 1, 1, 2)
        ref_reg, ref_cls = ref["reg"][0], ref["cls"][0]
        assert reg[order].shape == ref_reg.shape
        reg_err = (reg[order] - ref_reg).abs().max().item()
        cls_err = (out["pi"][order] - ref_cls).abs().max().item()
        print(f"{scene.scene_id}: max |reg| err {reg_err:.2e} m, max |cls| err {cls_err:.2e}")
        assert reg_err < 1e-4, scene.scene_id
        assert cls_err < 1e-5, scene.scene_id


@pytest.mark.slow
def test_loss_matches_the_official_pred_loss(official: types.SimpleNamespace) -> None:
    gen = torch.Generator().manual_seed(0)
    n, k, t = 40, 6, 30
    y = torch.cumsum(torch.randn(n, t, 2, generator=gen), 1)
    loc = (
        y.unsqueeze(1)
        + torch.randn(n, k, t, 2, generator=gen) * torch.rand(n, k, 1, 1, generator=gen) * 3
    )
    pi = torch.randn(n, k, generator=gen)
    valid = torch.rand(n, t, generator=gen) > 0.2
    valid[0] = False
    valid[1, 10:] = False
    valid[2, 1:] = False  # seen at the first future step only: LaneGCN leaves it out
    valid[3, 0], valid[3, 2:] = False, False
    config = dict(official.config)
    ref = official.Loss(config)(
        {"cls": [pi], "reg": [loc]}, {"gt_preds": [y], "has_preds": [valid]}
    )
    ours = lanegcn_loss(loc, pi, y, valid)
    assert int(ours["num_cls"]) == ref["num_cls"] and int(ours["num_reg"]) == ref["num_reg"]
    assert ref["num_cls"] > 0
    assert torch.allclose(ours["loss"], ref["loss"], rtol=1e-5)
    assert torch.allclose(ours["cls"], ref["cls_loss"] / ref["num_cls"], rtol=1e-5)
