"""Tests for the DenseTNT teacher: parameter counts, the outputs goal KD reads, frames,
batching, the official padding mode and the training loss."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from torch import Tensor
from torch_geometric.data import Batch
from torch_geometric.loader import DataLoader

from fokd_pyg.distill.goal_heatmap import (
    GoalHeatmapDistillation,
    GoalKDWarning,
    cell_probability,
)
from fokd_pyg.graph import SceneGraph
from fokd_pyg.nn.densetnt import DenseTNT
from fokd_pyg.nn.densetnt.goal_set import cell_samples, goal_set_value
from fokd_pyg.nn.densetnt.model import OBJECTIVES
from fokd_pyg.nn.frames import rotate_into
from fokd_pyg.nn.taps import TapRecorder

#: Modules of the official Argoverse 1 model that are built but never run.
NEVER_USED = {
    "point_level_sub_graph.layers_3": 768,
    "point_level_sub_graph.layers_4": 148_608,
    "point_level_cross_attention": 49_536,
    "laneGCN_L2L": 49_536,
    "laneGCN_L2A": 49_536,
    "decoder.decoder": 17_026,
    "decoder.goals_2D_decoder": 50_049,
}


def _count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_parameter_counts() -> None:
    teacher = DenseTNT()
    assert _count(teacher) == 687_166
    assert _count(teacher) + sum(NEVER_USED.values()) == 1_052_225
    assert _count(teacher.decoder.goals_2D_mlps) == 34_176
    assert _count(teacher.encoder) == 281_984 and _count(teacher.decoder) == 405_182
    names = {n for n, _ in teacher.named_parameters()}
    assert not {n for n in names for key in NEVER_USED if n.startswith(key)}


@pytest.fixture(scope="module")
def teacher() -> DenseTNT:
    torch.manual_seed(0)
    return DenseTNT(optimiser_steps=30).eval()


def test_teacher_outputs(teacher: DenseTNT, batch: Batch) -> None:
    with torch.no_grad(), TapRecorder(teacher) as taps:
        out = teacher(batch)
    num = batch["agent"].num_nodes
    focal = batch["agent"].focal_index
    assert out["loc"].shape == out["scale"].shape == (num, 6, 30, 2)
    assert out["pi"].shape == (num, 6) and (out["scale"] == 1).all()
    assert out["target_mask"].nonzero().view(-1).tolist() == focal.tolist()
    assert set(out["goal_agent"].tolist()) == set(focal.tolist())
    assert out["goal_batch"].tolist() == batch["agent"].batch[out["goal_agent"]].tolist()
    for agent in focal.tolist():
        lp = out["goal_log_prob"][out["goal_agent"] == agent]
        assert torch.logsumexp(lp, 0).item() == pytest.approx(0.0, abs=1e-5)
        assert lp.numel() > 150
    others = ~out["target_mask"]
    assert out["loc"][others].abs().sum() == 0
    assert (out["pi"][focal] <= 0).all()  # log of a mass
    for name in ("agent", "map", "fusion"):
        assert taps[name].value.shape == (num, 128)
    assert taps["decoder_hidden"].value.shape == (num, 6, 128)


def test_the_goal_frame_maps_the_trajectory_ends_onto_the_goals(
    teacher: DenseTNT, batch: Batch
) -> None:
    model = copy.deepcopy(teacher).train()  # the K most probable goals: dense goals
    with torch.no_grad():
        out = model(batch)
    for agent in batch["agent"].focal_index.tolist():
        origin, angle = out["goal_frame"][agent, :2], out["goal_frame"][agent, 2]
        ends = out["loc"][agent, :, -1]  # [K, 2], agent frame
        in_goal_frame = rotate_into(
            ends - origin, torch.cos(angle).expand(6), torch.sin(angle).expand(6)
        )
        goals = out["goal"][out["goal_agent"] == agent]
        lp = out["goal_log_prob"][out["goal_agent"] == agent]
        top = goals[torch.topk(lp, 6).indices]
        assert torch.allclose(in_goal_frame, top, atol=1e-4)
        # a student exactly on those ends, with a tiny scale, owns their cells
        mu = ends.expand(6, 6, 2)
        rot = rotate_into(
            (mu - origin).reshape(-1, 2), *(f(angle).expand(36) for f in (torch.cos, torch.sin))
        )
        p = cell_probability(top, rot.view(6, 6, 2), torch.full((6, 6, 2), 1e-2))
        assert (p > 0.99).all()


def _rigid(graph: SceneGraph, angle: float, shift: tuple[float, float]) -> SceneGraph:
    """A copy of the graph in a scene frame rotated by ``angle`` and shifted by ``shift``."""
    out = copy.deepcopy(graph)
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, s], [-s, c]])  # row vectors: v @ rot rotates by +angle
    agent, lane = out["agent"], out["lane"]
    observed = ~agent.padding_mask[:, : agent.x.shape[1], None]
    agent.pos = torch.where(observed, agent.pos @ rot + torch.tensor(shift), 0.0)
    agent.x, agent.y = agent.x @ rot, agent.y @ rot
    agent.heading = agent.heading + angle
    lane.position = lane.position @ rot + torch.tensor(shift)
    lane.vector = lane.vector @ rot
    return out


def test_outputs_do_not_depend_on_the_scene_frame(teacher: DenseTNT, graphs) -> None:
    model = copy.deepcopy(teacher).train()
    moved = _rigid(graphs[0], 0.7, (12.0, -30.0))
    with torch.no_grad():
        a, b = model(graphs[0]), model(moved)
    assert torch.allclose(a["goal_log_prob"], b["goal_log_prob"], atol=1e-3)
    assert torch.allclose(a["goal"], b["goal"], atol=1e-3)
    focal = int(graphs[0]["agent"].focal_index)
    assert torch.allclose(a["loc"][focal], b["loc"][focal], atol=1e-3)


@pytest.mark.parametrize("official_padding", [False, True])
def test_a_scene_alone_and_in_a_batch_agree(graphs, official_padding: bool) -> None:
    torch.manual_seed(0)
    model = DenseTNT(official_padding=official_padding).train()
    with torch.no_grad():
        alone = model(graphs[1])
        together = model(Batch.from_data_list(graphs))
    in_scene = together["goal_batch"] == 1
    assert torch.allclose(together["goal_log_prob"][in_scene], alone["goal_log_prob"], atol=1e-5)
    focal = int(together["agent" if False else "target_mask"].nonzero()[1])
    assert torch.allclose(
        together["loc"][focal], alone["loc"][int(graphs[1]["agent"].focal_index)], atol=1e-4
    )


def test_official_padding_changes_the_features(graphs) -> None:
    torch.manual_seed(0)
    clean = DenseTNT().eval()
    official = DenseTNT(official_padding=True).eval()
    official.load_state_dict(clean.state_dict())
    with torch.no_grad(), TapRecorder(clean) as a:
        clean(graphs[0])
    with torch.no_grad(), TapRecorder(official) as b:
        official(graphs[0])
    assert not torch.allclose(a["fusion"].value, b["fusion"].value, atol=1e-3)


def test_training_loss_and_gradients(batch: Batch) -> None:
    torch.manual_seed(0)
    model = DenseTNT().train()
    losses = model.training_loss(batch)
    assert set(losses) == {"loss", "lane", "goal", "completion"}
    assert all(torch.isfinite(v) for v in losses.values())
    assert losses["loss"].item() == pytest.approx(
        (losses["lane"] + losses["goal"] + losses["completion"]).item()
    )
    losses["loss"].backward()
    missing = {n.split(".")[1] for n, p in model.named_parameters() if p.grad is None}
    assert missing == {"goals_2D_mlps"}  # detached, as the official code


def test_a_scene_without_lanes_has_no_goals(graphs) -> None:
    torch.manual_seed(0)
    model = DenseTNT(map_range=1e-3, optimiser_steps=5).eval()  # no lane in range
    with torch.no_grad():
        out = model(graphs[0])
    assert out["goal"].shape == (0, 2) and out["target_mask"].sum() == 1
    assert out["loc"].abs().sum() == 0
    student_out = {"loc": torch.zeros_like(out["loc"]), "scale": torch.ones_like(out["loc"])}
    with pytest.warns(GoalKDWarning, match="1 target agent"):
        kd = GoalHeatmapDistillation()(student_out, out)
    assert kd["loss"].item() == 0.0


def _split_heat_map(goals: Tensor) -> Tensor:
    """Log-probabilities ``[G]`` of a heat map that splits the two objectives: 0.3 on the
    goal ``P`` farthest from the goals' mean; 0.7 shared by the 12 goals farthest from
    ``P`` that are at least 3 m apart and more than 20 m from ``P`` (a 2 m disc holds at
    most two of them, 0.117 < 0.3); nearly nothing elsewhere."""
    far = int((goals - goals.mean(0)).norm(dim=-1).argmax())
    probs = torch.full((goals.shape[0],), 1e-9)
    spread: list[int] = []
    for i in torch.argsort((goals - goals[far]).norm(dim=-1), descending=True).tolist():
        if (goals[i] - goals[far]).norm() <= 20.0:
            break
        if all((goals[i] - goals[j]).norm() >= 3.0 for j in spread):
            spread.append(i)
        if len(spread) == 12:
            break
    assert len(spread) == 12
    probs[spread] = 0.7 / len(spread)
    probs[far] = 0.3
    return (probs / probs.sum()).log()


def test_the_two_goal_objectives_choose_different_goals(teacher: DenseTNT, graphs) -> None:
    """With ``K = 1``: the miss-rate goal sits on ``P`` (30 % of the mass within 2 m, no
    other 2 m disc holds as much); the expected-minFDE goal is pulled away from ``P`` by
    the 70 % spread beyond 20 m; each is the better one by its own objective."""
    torch.manual_seed(0)
    # 64 restarts: one starts on P with near certainty (a restart starts on a random
    # kept goal, and the miss-rate objective is flat far from the mass)
    model = DenseTNT(num_modes=1, optimiser_steps=200, restarts=64).eval()
    model.decoder.goal_log_prob = lambda goals, *rest: _split_heat_map(goals)  # type: ignore[method-assign]
    single = next(iter(DataLoader([graphs[0]], batch_size=1)))
    chosen = {}
    for objective in ("miss_rate", "min_fde"):
        model.set_objective(objective)
        with torch.no_grad():
            out = model(single)
        agent = int(single["agent"].focal_index[0])
        angle = out["goal_frame"][agent, 2]
        end = out["loc"][agent, :, -1]  # [1, 2], the focal frame is its goal frame
        chosen[objective] = rotate_into(end, torch.cos(angle)[None], torch.sin(angle)[None])
    goals, lp = out["goal"], out["goal_log_prob"]
    p_far = goals[lp.argmax()]
    assert (chosen["miss_rate"] - p_far).norm() <= 2.0
    assert (chosen["min_fde"] - p_far).norm() > 5.0
    points, weights = cell_samples(goals, lp.exp())
    value = {
        (name, r): goal_set_value(goal[None], points, weights, r).item()
        for name, goal in chosen.items()
        for r in (OBJECTIVES["miss_rate"], OBJECTIVES["min_fde"])
    }
    assert value["miss_rate", 1.0] < value["min_fde", 1.0]  # fewer expected misses
    assert value["min_fde", 0.0] < value["miss_rate", 0.0]  # lower expected minFDE
    with pytest.raises(ValueError, match="goal objective must be one of miss_rate, min_fde"):
        model.set_objective("brier")


def test_without_the_goal_search_evaluation_takes_the_most_probable_goals(
    teacher: DenseTNT, batch: Batch
) -> None:
    model = copy.deepcopy(teacher).eval()
    with torch.no_grad():
        searched = model(batch)
        model.goal_search = False
        plain = model(batch)
        trained = copy.deepcopy(model).train()(batch)
    assert torch.equal(plain["loc"], trained["loc"]) and torch.equal(plain["pi"], trained["pi"])
    assert not torch.equal(plain["loc"], searched["loc"])
    for key in ("goal", "goal_log_prob", "goal_agent"):  # the heat map is the same
        assert torch.equal(plain[key], searched[key])


def test_the_goal_search_of_a_scene_does_not_depend_on_its_batch(graphs) -> None:
    """Each agent is searched alone, from the same seed: evaluating a scene alone or in a
    batch gives the same goal set (to float rounding of the heat map)."""
    torch.manual_seed(0)
    model = DenseTNT(optimiser_steps=100).eval()
    with torch.no_grad():
        alone = model(graphs[1])
        together = model(Batch.from_data_list(graphs))
    focal = int(graphs[0]["agent"].num_nodes + graphs[1]["agent"].focal_index)
    mine = int(graphs[1]["agent"].focal_index)
    torch.testing.assert_close(together["loc"][focal, :, -1], alone["loc"][mine, :, -1])
    torch.testing.assert_close(together["pi"][focal], alone["pi"][mine])


@pytest.mark.parametrize("input", ["map", "mapless"])
def test_recorded_taps_satisfy_the_decomposition_head_by_head(batch: Batch, input: str) -> None:
    """On the taps a distiller reads: ``fusion^h = W_a^h agent^h + W_m^h map^h`` for each
    head ``h`` (its ``D / H`` channels), with the weights of the same forward."""
    from fokd_pyg.nn.densetnt import MaplessDenseTNT
    from fokd_pyg.nn.densetnt.vectors import focal_frame

    torch.manual_seed(1)
    model = DenseTNT(optimiser_steps=5).eval() if input == "map" else MaplessDenseTNT().eval()
    with torch.no_grad():
        with TapRecorder(model, ["agent", "map", "fusion"]) as taps:
            model(batch)
        enc = model._run(batch)[1] if input == "map" else model.encoder(batch, focal_frame(batch))
    weights_a, weights_m = enc.graph.agent_weight, enc.graph.map_weight  # [N, H]
    heads = weights_a.shape[1]
    assert heads == 2
    f_g, f_a, f_m = (taps[k].value for k in ("fusion", "agent", "map"))
    width = f_g.shape[1] // heads
    for h in range(heads):
        part = slice(h * width, (h + 1) * width)
        rebuilt = weights_a[:, h, None] * f_a[:, part] + weights_m[:, h, None] * f_m[:, part]
        torch.testing.assert_close(f_g[:, part], rebuilt, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(weights_a + weights_m, torch.ones_like(weights_a))
    # across heads the weights differ, so the whole feature is no single mixture
    assert not torch.allclose(weights_a[:, 0], weights_a[:, 1])
