"""Output distillation from a goal-based teacher: its goal heat map against the student's
final-step modes.

A goal-based teacher (``output_distribution = "goal_heatmap"``) scores a set of candidate
goals per predicted agent instead of emitting ``K`` parametric modes. Its output carries,
besides ``loc`` / ``scale`` / ``pi`` for evaluation (``G`` goals, ``N`` agents):

* ``goal [G, 2]``: goal positions, in the *goal frame* of their agent (the frame in which
  the teacher's 1 m goal cells are axis-aligned);
* ``goal_log_prob [G]``: the teacher's log-probability of every goal;
* ``goal_agent [G]`` long: the agent (row of ``loc``) every goal belongs to;
* ``goal_batch [G]`` long: the scene of every goal (not read here);
* ``goal_frame [N, 3]``: origin ``(x, y)`` and angle ``theta`` of every agent's goal
  frame, in that agent's own frame (where ``loc`` lives): a point ``p`` of the agent frame
  has goal-frame coordinates ``rotate_into(p - origin, cos theta, sin theta)``;
* ``target_mask [N]`` bool: the agents the teacher predicts (and should have goals for).

The loss, per target agent (:func:`goal_heatmap_kd`):

1. ``G_i``: the teacher's ``top_n`` most probable goals of agent ``i`` (all when fewer),
   with ``P_t(g) = exp(lp_g) / sum_{g' in G_i} exp(lp_g')`` renormalised over ``G_i``;
2. the student's probability of the 1 m cell of ``g``::

       P_s(g) = max_k prod_{d in (x, y)} [F(z_d(g_d + 0.5)) - F(z_d(g_d - 0.5))],
       z_d(x) = (x - mu_kd) / s_kd

   with ``mu_k`` and ``s_k`` the mean and per-axis scale of student mode ``k`` at the last
   future step, moved into the goal frame, and ``F`` the student's standard CDF (normal
   ``Phi`` for a Gaussian student, Laplace for a Laplace one), clamped to
   ``[eps, 1 - eps]`` (``eps = 1e-6``). A rotation mixes the axes; the scales used are the
   marginal ones along the goal frame's axes, ``s_u^2 = cos^2 t s_x^2 + sin^2 t s_y^2``
   and ``s_v^2 = sin^2 t s_x^2 + cos^2 t s_y^2`` (the correlation a rotation creates is
   dropped; exact for rotations by multiples of 90 degrees). The ``max`` sends each goal's
   gradient to its best mode only;
3. ``BCE(P_s, P_t) = -[P_t log P_s + (1 - P_t) log(1 - P_s)]`` averaged over ``G_i``;

and the batch loss is the mean over the target agents that have goals. A target agent
without goals adds nothing; it is counted
(:attr:`GoalHeatmapDistillation.agents_without_goals`), reported with a
:class:`GoalKDWarning` and returned per batch as ``agents_without_goals`` (a training
run's log has its mean per batch, ``train/okd/agents_without_goals``). A batch where no
agent has goals gives a zero loss that is still connected to the student's graph.

Defaults (the FOKD paper's for a goal-based teacher): ``top_n = 100``, with the
teacher's ``paper_schedules`` for ``lambda_fd`` / ``lambda_od``.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor, nn
from torch_geometric.utils import scatter, softmax

from fokd_pyg.nn.taps import TapRecord

__all__ = [
    "GOAL_HEATMAP",
    "GOAL_KEYS",
    "PAPER_TOP_N",
    "GoalHeatmapDistillation",
    "GoalKDWarning",
    "cell_probability",
    "check_goal_student",
    "goal_heatmap_kd",
    "top_goals",
]

#: The ``output_distribution`` of a goal-based teacher.
GOAL_HEATMAP = "goal_heatmap"
#: Teacher output keys the goal KD reads.
GOAL_KEYS = ("goal", "goal_log_prob", "goal_agent", "goal_frame", "target_mask")
#: Teacher goals kept per agent (the paper's ``N``; the teacher cache stores as many).
PAPER_TOP_N = 100
#: Student laws whose standard CDF the cell probability knows.
STUDENT_DISTRIBUTIONS = ("gaussian", "laplace")


class GoalKDWarning(RuntimeWarning):
    """A target agent of a goal-based teacher has no goals (its goal KD is zero)."""


def check_goal_student(
    teacher: nn.Module | str, student: nn.Module | str, student_out: dict[str, Tensor] | None
) -> None:
    """Refuse a student that cannot be scored against a goal heat map.

    Args:
        teacher: The goal-based teacher (or its name).
        student: The student (or its name).
        student_out: One output of the student (None: check its declaration only).

    Raises:
        ValueError: Naming both models, when the student declares a law other than
            :data:`STUDENT_DISTRIBUTIONS` or its output has no ``scale``.
    """
    t_name = teacher if isinstance(teacher, str) else type(teacher).__name__
    s_name = student if isinstance(student, str) else type(student).__name__
    law = None if isinstance(student, str) else getattr(student, "output_distribution", None)
    if law is not None and law not in STUDENT_DISTRIBUTIONS:
        raise ValueError(
            f"the goal-heat-map teacher {t_name} needs a student with per-axis scales "
            f"({'/'.join(STUDENT_DISTRIBUTIONS)} modes), but the student {s_name} declares "
            f"{law!r}"
        )
    if student_out is not None and "scale" not in student_out:
        raise ValueError(
            f"the goal-heat-map teacher {t_name} scores the student's modes by their scales, "
            f"but the student {s_name} outputs no 'scale' (it has {sorted(student_out)})"
        )


def top_goals(log_prob: Tensor, agent: Tensor, top_n: int) -> Tensor:
    """Indices ``[G']`` of every agent's ``top_n`` most probable goals.

    Args:
        log_prob: ``[G]`` goal log-probabilities.
        agent: ``[G]`` long, agent of every goal.
        top_n: Goals kept per agent (all of an agent's goals when it has fewer).

    Returns:
        ``[G']`` long, grouped by agent, most probable first within an agent.
    """
    if top_n < 1:
        raise ValueError(f"top_n must be >= 1, got {top_n}")
    if log_prob.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=log_prob.device)
    order = torch.argsort(log_prob, descending=True, stable=True)
    order = order[torch.argsort(agent[order], stable=True)]  # by agent, then probability
    sorted_agent = agent[order]
    first = torch.ones_like(sorted_agent, dtype=torch.bool)
    first[1:] = sorted_agent[1:] != sorted_agent[:-1]
    position = torch.arange(order.numel(), device=order.device)
    start = position[first][torch.cumsum(first.long(), 0) - 1]
    return order[position - start < top_n]


def _interval_mass(lo: Tensor, hi: Tensor, distribution: str) -> Tensor:
    """``F(hi) - F(lo)`` of the standard law, computed on the side of the smaller tail."""
    if distribution == "gaussian":
        upper = torch.special.ndtr(-lo) - torch.special.ndtr(-hi)
        lower = torch.special.ndtr(hi) - torch.special.ndtr(lo)
    elif distribution == "laplace":

        def tail(z: Tensor) -> Tensor:  # P(Z > |z|)
            return 0.5 * torch.exp(-z.abs())

        upper = tail(lo) - tail(hi)
        lower = tail(hi) - tail(lo)
        middle = 1.0 - tail(lo) - tail(hi)
        return torch.where(lo >= 0, upper, torch.where(hi <= 0, lower, middle))
    else:
        raise ValueError(
            f"goal KD knows the student laws {STUDENT_DISTRIBUTIONS}, not {distribution!r}"
        )
    return torch.where(lo > 0, upper, lower)


def cell_probability(
    goal: Tensor, mu: Tensor, scale: Tensor, distribution: str = "gaussian", eps: float = 1e-6
) -> Tensor:
    """``P_s(g)``: the best mode's mass on the 1 m cell centred on each goal, clamped.

    Args:
        goal: ``[G, 2]`` goal positions.
        mu: ``[G, K, 2]`` every mode's mean, in the goal's frame.
        scale: ``[G, K, 2]`` positive per-axis scales along the same axes.
        distribution: The student's law, ``"gaussian"`` or ``"laplace"``.
        eps: Clamp ``[eps, 1 - eps]``.

    Returns:
        ``[G]``; its gradient reaches only each goal's best mode.
    """
    g = goal.unsqueeze(1)  # [G, 1, 2]
    lo = (g - 0.5 - mu) / scale
    hi = (g + 0.5 - mu) / scale
    per_mode = _interval_mass(lo, hi, distribution).prod(dim=-1)  # [G, K]
    return per_mode.max(dim=-1).values.clamp(eps, 1.0 - eps)


def _into_goal_frame(loc: Tensor, scale: Tensor, frame: Tensor) -> tuple[Tensor, Tensor]:
    """Means ``[G, K, 2]`` (agent frame) and per-axis scales ``[G, K, 2]`` in the goal
    frames ``frame [G, 3]`` (origin, angle) of every goal."""
    cos = torch.cos(frame[:, 2]).unsqueeze(1)  # [G, 1]
    sin = torch.sin(frame[:, 2]).unsqueeze(1)
    rel = loc - frame[:, None, :2]
    mu = torch.stack(
        (rel[..., 0] * cos + rel[..., 1] * sin, rel[..., 1] * cos - rel[..., 0] * sin), -1
    )
    var = scale.square()
    c2, s2 = cos.square(), sin.square()
    s_u = (c2 * var[..., 0] + s2 * var[..., 1]).sqrt()
    s_v = (s2 * var[..., 0] + c2 * var[..., 1]).sqrt()
    return mu, torch.stack((s_u, s_v), -1)


def goal_heatmap_kd(
    student_loc: Tensor,
    student_scale: Tensor,
    goal: Tensor,
    goal_log_prob: Tensor,
    goal_agent: Tensor,
    goal_frame: Tensor | None = None,
    top_n: int = 100,
    distribution: str = "gaussian",
    eps: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """Goal heat-map KD (module docstring).

    Args:
        student_loc: ``[N, K, T, 2]`` student means in each agent's own frame.
        student_scale: ``[N, K, T, 2]`` positive per-axis scales.
        goal: ``[G, 2]`` teacher goals in their agent's goal frame.
        goal_log_prob: ``[G]`` teacher log-probabilities (detached here).
        goal_agent: ``[G]`` long, row of ``student_loc`` of every goal.
        goal_frame: ``[N, 3]`` origin and angle of every agent's goal frame in its own
            frame (None: the goal frame is the agent frame).
        top_n: Goals kept per agent.
        distribution: The student's law.
        eps: Probability clamp.

    Returns:
        ``(loss, per_agent)``: the scalar mean over agents with goals, and ``[N]`` every
        agent's mean BCE (zero without goals).
    """
    if student_scale.shape != student_loc.shape:
        raise ValueError(
            f"student scale {list(student_scale.shape)} vs loc {list(student_loc.shape)}"
        )
    if goal.dim() != 2 or goal.shape[-1] != 2 or goal_log_prob.shape != goal.shape[:1]:
        raise ValueError(
            f"goal must be [G, 2] with goal_log_prob [G], got {list(goal.shape)} and "
            f"{list(goal_log_prob.shape)}"
        )
    num = student_loc.shape[0]
    zero = (student_loc.sum() + student_scale.sum()) * 0.0
    per_agent = student_loc.new_zeros(num)
    keep = top_goals(goal_log_prob.detach(), goal_agent, top_n)
    if keep.numel() == 0:
        return zero, per_agent
    goal, agent = goal[keep].to(student_loc.dtype), goal_agent[keep]
    target = softmax(goal_log_prob[keep].detach().to(student_loc.dtype), agent, num_nodes=num)
    loc, scale = student_loc[agent, :, -1], student_scale[agent, :, -1]  # [G, K, 2]
    if goal_frame is not None:
        loc, scale = _into_goal_frame(loc, scale, goal_frame[agent].to(loc.dtype))
    p = cell_probability(goal, loc, scale, distribution, eps)
    bce = -(target * torch.log(p) + (1.0 - target) * torch.log1p(-p))  # [G]
    per_agent = scatter(bce, agent, dim=0, dim_size=num, reduce="mean")
    has_goal = torch.zeros(num, dtype=torch.bool, device=agent.device)
    has_goal[agent] = True
    return per_agent[has_goal].mean(), per_agent


class GoalHeatmapDistillation(nn.Module):
    """Output KD from a goal-based teacher (module docstring); no trainable parameters.

    Called as :class:`~fokd_pyg.distill.output.OutputDistillation` is, so that the
    :class:`~fokd_pyg.distill.Distiller` treats both alike.

    Args:
        top_n: Teacher goals kept per agent (``N = 100`` in the paper).
        student_distribution: The student's law (its CDF scores the cells).
        teacher_name: Named in errors.
        student_name: Named in errors.
        eps: Probability clamp.
    """

    #: Teacher output keys this loss reads.
    teacher_keys = GOAL_KEYS

    def __init__(
        self,
        top_n: int = PAPER_TOP_N,
        student_distribution: str = "gaussian",
        teacher_name: str = "teacher",
        student_name: str = "student",
        eps: float = 1e-6,
    ) -> None:
        super().__init__()
        if top_n < 1:
            raise ValueError(f"top_n must be >= 1, got {top_n}")
        if student_distribution not in STUDENT_DISTRIBUTIONS:
            raise ValueError(
                f"the goal-heat-map teacher {teacher_name} needs a student with per-axis "
                f"scales, but the student {student_name} declares {student_distribution!r}"
            )
        self.top_n, self.student_distribution, self.eps = top_n, student_distribution, eps
        self.teacher_name, self.student_name = teacher_name, student_name
        #: Target agents seen without any teacher goal, over this module's lifetime.
        self.agents_without_goals = 0

    def forward(
        self,
        student_out: dict[str, Tensor],
        teacher_out: dict[str, Tensor],
        hidden: TapRecord | Tensor | None = None,
        valid: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """``{"reg", "cls", "loss"}``: ``reg`` the goal KD, ``cls`` zero (the heat map has
        no mode logits to match); ``hidden``, ``valid`` and ``generator`` are unused.

        Args:
            student_out: Student output (``loc``, ``scale``).
            teacher_out: Teacher output with :data:`GOAL_KEYS`.
        """
        check_goal_student(self.teacher_name, self.student_name, student_out)
        missing = [k for k in GOAL_KEYS if k not in teacher_out]
        if missing:
            raise KeyError(
                f"the goal-heat-map teacher {self.teacher_name} output lacks {missing} "
                "(goal KD needs them)"
            )
        loc, scale = student_out["loc"], student_out["scale"]
        loss, _ = goal_heatmap_kd(
            loc,
            scale,
            teacher_out["goal"],
            teacher_out["goal_log_prob"],
            teacher_out["goal_agent"],
            teacher_out["goal_frame"],
            self.top_n,
            self.student_distribution,
            self.eps,
        )
        targets = teacher_out["target_mask"].bool()
        has_goal = torch.zeros_like(targets)
        has_goal[teacher_out["goal_agent"]] = True
        lacking = int((targets & ~has_goal).sum())
        if lacking:
            self.agents_without_goals += lacking
            warnings.warn(
                f"{lacking} target agent(s) of the goal-heat-map teacher {self.teacher_name} "
                f"have no goals: their goal KD is zero ({self.agents_without_goals} so far)",
                GoalKDWarning,
                stacklevel=2,
            )
        return {
            "reg": loss,
            "cls": loss.new_zeros(()),
            "loss": loss,
            "agents_without_goals": loss.new_tensor(float(lacking)),
        }
