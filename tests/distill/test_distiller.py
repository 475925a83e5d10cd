"""Tests for fokd_pyg/distill/distiller.py with toy backbones on real SceneGraph batches."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.data import Batch
from torch_geometric.utils import scatter

from fokd_pyg.distill.distiller import Distiller
from fokd_pyg.distill.schedule import Constant, StepDecay
from fokd_pyg.graph import build_graph, mapless
from fokd_pyg.nn.taps import Tap
from fokd_pyg.scene import Scene
from fokd_pyg.training.objective import predictor_of

T_OBS, T_FUT, K = 4, 3, 3
ALL_TAPS = ("agent", "map", "fusion", "global", "decoder_hidden")


def _scene(scene_id: str, shift: float = 0.0, t_obs: int = T_OBS, t_fut: int = T_FUT) -> Scene:
    """Four agents (one without history, one gone at the current step) and a straight lane."""
    t = t_obs + t_fut
    steps = np.arange(t, dtype=np.float32)
    pos = np.zeros((4, t, 2), np.float32)
    pos[0, :, 0] = steps + shift  # AV / focal, along +x
    pos[1, :, 0], pos[1, :, 1] = 5.0, steps  # along +y
    pos[2] = [3.0, -4.0]  # observed at the current step only
    pos[3, :, 0] = -steps  # observed at the first two steps only
    valid = np.ones((4, t), bool)
    valid[2, : t_obs - 1] = False
    valid[2, t_obs:] = False
    valid[3, 2:] = False
    lanes = 6
    return Scene(
        scene_id=scene_id,
        positions=pos,
        valid=valid,
        agent_type=np.array([0, 0, 1, 2], np.int64),
        focal=0,
        historical_steps=t_obs,
        av=0,
        lane_start=np.stack([np.arange(lanes) * 2.0 - 4.0, np.ones(lanes)], 1).astype(np.float32),
        lane_vector=np.tile(np.array([[2.0, 0.0]], np.float32), (lanes, 1)),
        lane_id=np.zeros(lanes, np.int64),
        is_intersection=np.zeros(lanes, bool),
        turn_direction=np.zeros(lanes, np.int64),
        traffic_control=np.zeros(lanes, bool),
    )


def _batch() -> Batch:
    return Batch.from_data_list([build_graph(_scene("a")), build_graph(_scene("b", 1.5))])


class Toy(nn.Module):
    """A minimal backbone with the output protocol and the five taps."""

    output_distribution = "laplace"
    distill_taps = ("agent", "map", "fusion", "global")
    decoder_hidden_tap = "decoder_hidden"
    paper_schedules = ("10,0.1@10", "1,0.1@10,0.01@20,0.001@40")

    def __init__(
        self,
        map_nodes: str = "lane",
        dim: int = 8,
        map_dim: int = 8,
        per_mode_hidden: bool = True,
        dropout: float = 0.0,
        taps: tuple[str, ...] = ALL_TAPS,
    ) -> None:
        super().__init__()
        self.map_nodes, self.dim, self.per_mode = map_nodes, dim, per_mode_hidden
        self.agent_enc = nn.Linear(2 * T_OBS, dim)
        self.map_enc = nn.Linear(4, map_dim)
        self.fuse = nn.Linear(dim + map_dim, dim)
        self.glob = nn.Sequential(nn.Linear(dim, dim), nn.Dropout(dropout))
        self.modes = nn.Linear(dim, K * dim if per_mode_hidden else dim)
        self.head = nn.Linear(dim, (1 if per_mode_hidden else K) * T_FUT * 4)
        self.pi_head = nn.Linear(dim, 1 if per_mode_hidden else K)
        self.taps = nn.ModuleDict({name: Tap(name) for name in taps})

    @property
    def requires_map(self) -> bool:
        return self.map_nodes == "lane"

    def _tap(self, name: str, x: Tensor, mask: Tensor | None = None) -> Tensor:
        return self.taps[name](x, mask) if name in self.taps else x

    def forward(self, data: Batch) -> dict[str, Tensor]:
        agent = data["agent"]
        n = agent.num_nodes
        if self.map_nodes not in data.node_types:
            raise ValueError(f"Toy(map_nodes={self.map_nodes!r}) needs {self.map_nodes!r} nodes")
        mask = ~agent.padding_mask[:, T_OBS - 1]
        a = self._tap("agent", torch.relu(self.agent_enc(agent.x.flatten(1))), mask)
        store = data[self.map_nodes]
        src, dst = data[self.map_nodes, "to", "agent"].edge_index
        rel = torch.cat([store.position[src] - agent.pos[dst, -1], store.vector[src]], -1)
        m = self._tap("map", scatter(self.map_enc(rel), dst, 0, n, reduce="mean"), mask)
        f = self._tap("fusion", torch.relu(self.fuse(torch.cat([a, m], -1))), mask)
        g = self._tap("global", self.glob(f), mask)
        h = torch.relu(self.modes(g))
        h = self._tap("decoder_hidden", h.view(n, K, self.dim) if self.per_mode else h)
        o = self.head(h).view(n, K, T_FUT, 4)
        return {
            "loc": o[..., :2],
            "scale": F.elu(o[..., 2:]) + 1.0 + 1e-3,
            "pi": self.pi_head(h).view(n, K),
        }


class GaussToy(Toy):
    output_distribution = "gaussian"


def _pair(**kwargs: object) -> tuple[Toy, Toy]:
    torch.manual_seed(0)
    return Toy("lane", map_dim=8), Toy("proxy", map_dim=6, **kwargs)  # type: ignore[arg-type]


def _scalars(losses: dict[str, Tensor]) -> dict[str, float]:
    return {k: float(v.detach()) for k, v in losses.items()}


def test_losses_are_named_scalars_combined_by_the_schedules() -> None:
    teacher, student = _pair()
    batch = _batch()
    d = Distiller.from_example(teacher, student, batch)
    dims = {n: (m.student_dim, m.teacher_dim) for n, m in d.feature_kd.items()}
    assert dims == {"agent": (8, 8), "map": (6, 8), "fusion": (8, 8), "global": (8, 8)}
    assert [n for n, m in d.feature_kd.items() if m.projector is not None] == ["map"]
    for epoch, (w_fd, w_od) in ((0, (10.0, 1.0)), (10, (0.1, 0.1)), (45, (0.1, 0.001))):
        g = torch.Generator().manual_seed(0)
        losses = d(batch, epoch, generator=g)
        assert all(v.dim() == 0 for v in losses.values())
        v = _scalars(losses)
        fkd_taps = sum(v[f"fkd/{n}"] for n in ("agent", "map", "fusion", "global"))
        assert v["fkd"] == pytest.approx(fkd_taps, rel=1e-6)
        assert v["okd"] == pytest.approx(v["okd/reg"] + v["okd/cls"], rel=1e-6)
        assert v["pred"] == pytest.approx(v["pred/reg"] + v["pred/cls"], rel=1e-6)
        assert (v["lambda_fd"], v["lambda_od"]) == pytest.approx((w_fd, w_od))
        expected = v["pred"] + w_fd * v["fkd"] + w_od * v["okd"]
        assert v["loss"] == pytest.approx(expected, rel=1e-5)


def test_teacher_is_frozen_in_eval_under_no_grad() -> None:
    torch.manual_seed(0)
    teacher, student = Toy("lane", dropout=0.5), Toy("proxy", dropout=0.5)
    d = Distiller.from_example(teacher, student, _batch(), lambda_fd=1.0, lambda_od=1.0)
    d.train()
    assert not d.teacher.training and d.student.training and d.feature_kd.training
    assert all(not p.requires_grad for p in teacher.parameters())
    batch = _batch()
    first, second = d.run_teacher(batch), d.run_teacher(batch)  # dropout would differ
    torch.testing.assert_close(first["out"]["loc"], second["out"]["loc"])
    assert not first["out"]["loc"].requires_grad and not first["taps"]["map"].value.requires_grad
    d(batch, 0)["loss"].backward()
    assert all(p.grad is None for p in teacher.parameters())
    assert all(p.grad is not None for p in d.student.parameters())
    heads = [*d.feature_kd.parameters(), *d.output_kd.parameters()]
    assert heads and all(p.grad is not None for p in heads)
    assert {id(p) for p in d.trainable_parameters()}.isdisjoint(
        {id(p) for p in teacher.parameters()}
    )


def test_training_pulls_student_features_toward_the_teacher() -> None:
    teacher, student = _pair()
    batch = _batch()
    d = Distiller.from_example(teacher, student, batch, lambda_fd=1.0, lambda_od=0.0)
    opt = torch.optim.Adam(d.trainable_parameters(), lr=1e-2)
    start = _scalars(d(batch, 0))
    for _ in range(60):
        opt.zero_grad()
        d(batch, 0)["loss"].backward()
        opt.step()
    end = _scalars(d(batch, 0))
    assert end["fkd/agent"] < start["fkd/agent"] - 0.05
    assert end["loss"] < start["loss"]


def test_cached_teacher_outputs_replace_the_teacher() -> None:
    teacher, student = _pair()
    batch = _batch()
    live = Distiller.from_example(teacher, student, batch)
    cached = Distiller(
        None,
        copy.deepcopy(student),
        {n: (m.student_dim, m.teacher_dim) for n, m in live.feature_kd.items()},
        hidden_dim=8,
        future_steps=T_FUT,
        teacher_distribution="laplace",
    )
    cached.load_state_dict(live.state_dict(), strict=False)
    cache = live.run_teacher(batch)
    a = live(batch, 3, generator=torch.Generator().manual_seed(5))
    b = cached(batch, 3, teacher_outputs=cache, generator=torch.Generator().manual_seed(5))
    assert _scalars(a) == pytest.approx(_scalars(b), rel=1e-6)
    with pytest.raises(RuntimeError, match="no teacher: pass teacher_outputs"):
        cached(batch, 0)
    del cache["taps"]["fusion"]
    with pytest.raises(KeyError, match="tap 'fusion' is missing from the teacher outputs"):
        cached(batch, 0, teacher_outputs=cache)


def test_missing_tap_names_the_tap_and_the_model() -> None:
    teacher = Toy("lane")
    with pytest.raises(KeyError, match=r"tap 'global' is missing on the student \(Toy\)"):
        Distiller.from_example(teacher, Toy("proxy", taps=("agent", "map", "fusion")), _batch())
    with pytest.raises(KeyError, match=r"tap 'map' is missing on the teacher \(Toy\)"):
        Distiller.from_example(Toy("lane", taps=("agent",)), Toy("proxy"), _batch())
    no_hidden = Toy("proxy", taps=("agent", "map", "fusion", "global"))
    with pytest.raises(KeyError, match="tap 'decoder_hidden' is missing on the student"):
        Distiller.from_example(teacher, no_hidden, _batch())


def test_projected_taps_outside_the_distilled_ones() -> None:
    teacher, student = Toy("lane"), Toy("proxy")
    only_agent = Distiller.from_example(teacher, student, _batch(), feature_taps=["agent"])
    assert list(only_agent.feature_kd) == ["agent"]  # the default projected "map" is ignored
    with pytest.raises(KeyError, match="tap 'mpa' is missing on the student"):
        Distiller.from_example(teacher, student, _batch(), projected_taps=("mpa",))
    # a student without a map tap distils its other taps under the default projection
    no_map = Toy("proxy", taps=("agent", "fusion", "global", "decoder_hidden"))
    d = Distiller.from_example(teacher, no_map, _batch(), feature_taps=["agent", "global"])
    assert list(d.feature_kd) == ["agent", "global"]
    assert all(m.projector is None for m in d.feature_kd.values())


def test_shape_errors_name_both_shapes() -> None:
    teacher, student = Toy("lane", dim=16), Toy("proxy", dim=8)
    with pytest.raises(ValueError, match="tap 'agent': student width 8 != teacher width 16"):
        Distiller.from_example(teacher, student, _batch())
    teacher, student = _pair()
    batch = _batch()
    d = Distiller.from_example(teacher, student, batch)
    cache = d.run_teacher(batch)
    cache["taps"]["map"].value = cache["taps"]["map"].value[:-1]
    cache["taps"]["map"].mask = None
    rows = batch["agent"].num_nodes
    with pytest.raises(ValueError, match=rf"after projection has shape \[{rows}, 8\], teacher "):
        d(batch, 0, teacher_outputs=cache)


def test_teacher_given_a_mapless_batch_raises_its_own_error() -> None:
    teacher, student = _pair()
    d = Distiller.from_example(teacher, student, _batch())
    with pytest.raises(ValueError, match="Toy\\(map_nodes='lane'\\) needs 'lane' nodes"):
        d(mapless(_batch()), 0)


def test_exported_student_is_exactly_a_mapless_model() -> None:
    teacher, student = _pair()
    d = Distiller.from_example(teacher, student, _batch())
    exported = d.export_student()
    baseline = Toy("proxy", map_dim=6)  # a mapless model trained without KD
    ours = {k: tuple(v.shape) for k, v in exported.state_dict().items()}
    assert ours == {k: tuple(v.shape) for k, v in baseline.state_dict().items()}
    n_params = sum(p.numel() for p in exported.parameters())
    assert n_params == sum(p.numel() for p in baseline.parameters())
    assert predictor_of(d) is d.student
    assert exported is not d.student
    baseline.load_state_dict(exported.state_dict())  # strict
    exported.agent_enc.weight.data.zero_()
    assert d.student.agent_enc.weight.abs().sum() > 0  # a copy


def test_switches_drop_their_heads() -> None:
    teacher, student = _pair()
    batch = _batch()
    plain = Distiller.from_example(teacher, student, batch, variational=False)
    assert all(m.variance is None for m in plain.feature_kd.values())
    no_fkd = Distiller.from_example(teacher, student, batch, feature_kd=False)
    no_okd = Distiller.from_example(teacher, student, batch, output_kd=False)
    assert len(no_fkd.feature_kd) == 0 and no_okd.output_kd is None
    v = _scalars(no_fkd(batch, 0))
    assert v["fkd"] == 0.0 and not any(k.startswith("fkd/") for k in v)
    v = _scalars(no_okd(batch, 0))
    assert v["okd"] == 0.0 and "okd/reg" not in v
    assert v["loss"] == pytest.approx(v["pred"] + 10.0 * v["fkd"], rel=1e-5)


def test_gaussian_backbones_with_per_agent_hidden_plug_in() -> None:
    torch.manual_seed(0)
    teacher = GaussToy("lane", per_mode_hidden=False)
    student = GaussToy("proxy", per_mode_hidden=False)
    batch = _batch()
    d = Distiller.from_example(
        teacher, student, batch, lambda_fd=Constant(2.0), lambda_od="5", num_samples=3
    )
    assert d.output_kd.student_distribution == d.output_kd.teacher_distribution == "gaussian"
    assert d.output_kd.scale_head.linear.out_features == K * T_FUT * 2
    v = _scalars(d(batch, 7))
    assert v["loss"] == pytest.approx(v["pred"] + 2.0 * v["fkd"] + 5.0 * v["okd"], rel=1e-5)
    # Gaussian prediction NLL includes 0.5 log(2 pi) per element; Laplace log 2.
    assert math.isfinite(v["okd/reg"])


def test_output_kd_without_mode_kd_drops_only_the_cross_entropy() -> None:
    teacher, student = _pair()
    batch = _batch()
    with_ce = _scalars(Distiller.from_example(teacher, student, batch, lambda_od=1.0)(batch))
    d = Distiller.from_example(teacher, student, batch, lambda_od=1.0, mode_kd=False)
    without = _scalars(d(batch))
    assert with_ce["okd/cls"] > 0 and without["okd/cls"] == 0.0
    assert without["okd"] == pytest.approx(without["okd/reg"])


def test_default_schedules_and_taps_are_the_teachers_declaration() -> None:
    teacher, student = _pair()
    teacher.paper_schedules = ("3,0.5@2", "7")  # the teacher's, not the class's
    d = Distiller.from_example(teacher, student, _batch())
    assert d.lambda_fd == StepDecay(3.0, [2], values=[0.5]) and d.lambda_od == Constant(7.0)
    assert d.feature_taps == teacher.distill_taps
    teacher.distill_taps = ("agent", "global")
    assert Distiller.from_example(teacher, student, _batch()).feature_taps == ("agent", "global")


def test_a_model_without_the_contract_is_refused_naming_the_field() -> None:
    teacher, student = _pair()
    teacher.paper_schedules = None  # type: ignore[assignment]
    with pytest.raises(AttributeError, match="teacher .Toy. declares no paper_schedules"):
        Distiller.from_example(teacher, student, _batch())


def _hivt_scene(scene_id: str) -> Scene:
    return _scene(scene_id, t_obs=20, t_fut=30)


def test_real_hivt_64_teacher_and_student() -> None:
    hivt = pytest.importorskip("fokd_pyg.nn.hivt")
    torch.manual_seed(0)
    teacher = hivt.HiVT(embed_dim=64, input="map").eval()
    student = hivt.HiVT(embed_dim=64, input="mapless")
    batch = Batch.from_data_list([build_graph(_hivt_scene("h"))])
    d = Distiller.from_example(teacher, student, batch)
    assert [n for n, m in d.feature_kd.items() if m.projector is not None] == ["map"]
    losses = d(batch, 0)
    losses["loss"].backward()
    assert all(math.isfinite(float(v)) for v in losses.values())
    assert all(p.grad is None for p in teacher.parameters())
    baseline = hivt.HiVT(embed_dim=64, input="mapless")
    exported = d.export_student().state_dict()
    assert {k: v.shape for k, v in exported.items()} == {
        k: v.shape for k, v in baseline.state_dict().items()
    }
