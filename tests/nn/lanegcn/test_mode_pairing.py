"""Output KD's mode pairing for LaneGCN: student rank k with teacher rank k (model.py).

The teacher's modes come out of its header sorted by score, so the default ``index``
pairing reads ranks, not regression heads. These tests build a teacher whose rank order
differs from its head order and check which teacher trajectory each student mode is
distilled towards.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from fokd_pyg.distill import Distiller
from fokd_pyg.nn.frames import to_agent_frame
from fokd_pyg.nn.lanegcn import LaneGCN
from fokd_pyg.nn.taps import TapRecorder
from fokd_pyg.scene import Scene


def _head_order_loc(model: LaneGCN, batch: object) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loc [N, K, T, 2], score [N, K])`` of ``model`` in *head* order (entry k is
    regression head k), agent frame, from the header's unsorted decode of the ``global``
    tap."""
    with torch.no_grad(), TapRecorder(model, ["global"]) as taps:
        model(batch)
    offset, score, _ = model.header.decode(taps["global"].value)
    n = offset.shape[0]
    heading = batch["agent"].heading  # type: ignore[index]
    return to_agent_frame(offset.reshape(n, -1, 2), heading).view(offset.shape), score


def _sharp_teacher(make_model: Callable[..., LaneGCN]) -> LaneGCN:
    """A seeded teacher whose head ``k`` heads off 10 m in its own direction (angle
    ``k * 60`` degrees, scene frame: distinct trajectories per head); output KD's
    targets are its trajectories (LaneGCN is a deterministic teacher)."""
    teacher = make_model("map", seed=0)
    steps = torch.arange(1, 31, dtype=torch.float32).unsqueeze(1) / 3.0  # [T, 1]
    with torch.no_grad():
        for k, out in enumerate(teacher.header.reg_out):
            angle = torch.tensor(k * torch.pi / 3)
            out.bias.copy_((steps * torch.stack([angle.cos(), angle.sin()])).view(-1))
    return teacher


def test_lanegcn_recipes_keep_the_index_pairing() -> None:
    for name, recipe in LaneGCN.recipes.items():
        assert recipe.distill.get("mode_matching", "index") == "index", name


def test_teacher_outputs_its_modes_by_rank_not_by_head(
    make_scene: Callable[..., Scene],
    make_batch: Callable[..., object],
    make_model: Callable[..., LaneGCN],
) -> None:
    batch = make_batch([make_scene(0), make_scene(1, num_agents=8)])
    teacher = _sharp_teacher(make_model)
    head_loc, head_score = _head_order_loc(teacher, batch)
    order = head_score.argsort(dim=1, descending=True)  # [N, K]: the head of rank k
    current = batch["agent"].padding_mask[:, 19].logical_not()  # type: ignore[index]
    identity = torch.arange(6).expand_as(order)
    assert bool((order != identity)[current].any(1).all())  # every agent is permuted
    with torch.no_grad():
        out = teacher(batch)
    rows = torch.arange(order.shape[0]).unsqueeze(1)
    assert torch.allclose(out["loc"], head_loc[rows, order], atol=1e-5)
    assert torch.allclose(out["pi"], head_score[rows, order])
    assert not torch.allclose(out["loc"][current], head_loc[current], atol=1e-2)


def test_student_mode_k_is_distilled_towards_teacher_rank_k(
    make_scene: Callable[..., Scene],
    make_batch: Callable[..., object],
    make_model: Callable[..., LaneGCN],
) -> None:
    """With the teacher's trajectories as targets and the adjusted scale at its initial 1,
    output KD's regression term is ``mean((mu_t - mu_s)^2) / 2`` over the valid steps: it names the
    teacher trajectory each student mode is pulled towards."""
    batch = make_batch([make_scene(0), make_scene(1, num_agents=8)])
    teacher, student = _sharp_teacher(make_model), make_model("mapless", seed=1)
    distiller = Distiller.from_example(teacher, student, batch)
    assert distiller.output_kd is not None
    assert distiller.output_kd.mode_matching == "index"  # type: ignore[union-attr]
    distiller.train()
    losses = distiller(batch, generator=torch.Generator().manual_seed(0))

    with torch.no_grad():
        s_loc = student(batch)["loc"]  # the student's modes, by its own rank
        t_rank = teacher(batch)["loc"]  # the teacher's, by rank
    t_head, _ = _head_order_loc(teacher, batch)
    _, valid = distiller.targets(batch)
    weight = valid[:, None, :, None].expand_as(s_loc).to(s_loc.dtype)

    def expected(target: torch.Tensor) -> float:
        return float(((target - s_loc).square() * weight).sum() / weight.sum() / 2)

    by_rank = expected(t_rank)
    assert abs(float(losses["okd/reg"].detach()) - by_rank) < 1e-3 * by_rank

    # per mode: the gradient on student mode k pulls it towards teacher rank k
    with TapRecorder(student, ["decoder_hidden"]) as taps:
        out = student(batch)
    parts = distiller.output_kd(out, teacher(batch), taps["decoder_hidden"], valid)
    (grad,) = torch.autograd.grad(parts["reg"], out["loc"])
    pull = -grad * weight.sum()  # = (mu_t - mu_s) at valid steps
    target = out["loc"].detach() + pull
    steps = valid[:, None, :, None].expand_as(target)
    assert torch.allclose(target[steps], t_rank[steps], atol=1e-2)
    assert not torch.allclose(target[steps], t_head[steps], atol=1e-1)


def test_output_kd_scores_the_teacher_trajectories_not_samples(
    make_scene: Callable[..., Scene],
    make_batch: Callable[..., object],
    make_model: Callable[..., LaneGCN],
) -> None:
    """LaneGCN declares ``deterministic_output``: the Distiller scores the teacher's
    trajectories themselves, so the loss does not depend on the sampling seed or on
    ``num_samples``."""
    batch = make_batch([make_scene(0), make_scene(1, num_agents=8)])
    teacher, student = _sharp_teacher(make_model), make_model("mapless", seed=1)
    losses = []
    for samples, seed in ((1, 0), (8, 1)):
        distiller = Distiller.from_example(teacher, student, batch, num_samples=samples)
        assert distiller.deterministic_teacher
        assert distiller.output_kd.teacher_means  # type: ignore[union-attr]
        distiller.train()
        losses.append(distiller(batch, generator=torch.Generator().manual_seed(seed))["okd/reg"])
    assert torch.equal(losses[0], losses[1])


def test_the_classification_term_is_the_cross_entropy_of_the_scores_at_half_temperature(
    make_scene: Callable[..., Scene],
    make_batch: Callable[..., object],
    make_model: Callable[..., LaneGCN],
) -> None:
    """``okd/cls`` of a LaneGCN pair is ``CE(softmax(pi_t / 0.5), log_softmax(pi_s / 0.5))``
    of the header's rank-sorted scores, averaged over the agents with a valid future step."""
    batch = make_batch([make_scene(0), make_scene(1, num_agents=8)])
    teacher, student = _sharp_teacher(make_model), make_model("mapless", seed=1)
    distiller = Distiller.from_example(teacher, student, batch)
    assert distiller.output_kd is not None and distiller.output_kd.tau == 0.5  # type: ignore[union-attr]
    distiller.train()
    losses = distiller(batch, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        pi_s, pi_t = student(batch)["pi"], teacher(batch)["pi"]
    _, valid = distiller.targets(batch)
    rows = valid.any(dim=-1)
    ce = -(torch.softmax(pi_t / 0.5, -1) * torch.log_softmax(pi_s / 0.5, -1)).sum(-1)
    want = float(ce[rows].mean())
    assert abs(float(losses["okd/cls"].detach()) - want) < 1e-5 * max(1.0, want)
    at_one = -(torch.softmax(pi_t, -1) * torch.log_softmax(pi_s, -1)).sum(-1)[rows].mean()
    assert abs(float(at_one) - want) > 1e-3  # the temperature matters on these scores
