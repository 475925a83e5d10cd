"""fokd_pyg/nn/lanegcn/header.py: regression, goal scores and the mode order."""

from __future__ import annotations

import torch

from fokd_pyg.nn.lanegcn.header import Header


def test_header_sorts_modes_by_score_and_keeps_them_together() -> None:
    torch.manual_seed(0)
    header = Header(16, future_steps=5, num_modes=4).eval()
    x = torch.randn(3, 16)
    with torch.no_grad():
        offset, score, hidden = header(x)
        raw_hidden = torch.stack([b(x) for b in header.reg_hidden], 1)
        raw = torch.stack([o(raw_hidden[:, k]) for k, o in enumerate(header.reg_out)], 1)
        raw = raw.view(3, 4, 5, 2)
        raw_score = header.goal(x, raw[:, :, -1])
    assert offset.shape == (3, 4, 5, 2) and score.shape == (3, 4) and hidden.shape == (3, 4, 16)
    assert bool((score[:, :-1] >= score[:, 1:]).all())
    for n in range(3):
        for k in range(4):
            j = int((raw_score[n] == score[n, k]).nonzero()[0, 0])
            assert torch.equal(offset[n, k], raw[n, j]) and torch.equal(
                hidden[n, k], raw_hidden[n, j]
            )


def test_goal_scorer_reads_the_detached_goal() -> None:
    torch.manual_seed(0)
    header = Header(8, future_steps=3, num_modes=2)
    _, score, _ = header(torch.randn(2, 8))
    score.sum().backward()
    assert all(p.grad is None for p in header.reg_out.parameters())
    assert header.goal.score.weight.grad is not None


def test_goal_scorer_embeds_current_minus_goal() -> None:
    torch.manual_seed(0)
    header = Header(8, future_steps=3, num_modes=2)
    x, goal = torch.randn(2, 8), torch.randn(2, 2, 2)
    rel = header.goal.rel_embed(-goal.view(4, 2))
    fused = header.goal.fuse(torch.cat([rel, x.repeat_interleave(2, 0)], -1))
    ref = header.goal.score(header.goal.hidden(fused)).view(2, 2)
    assert torch.allclose(header.goal(x, goal), ref)


def test_header_parameters() -> None:
    assert sum(p.numel() for p in Header(128, 30, 6).parameters()) == 329_577
