from __future__ import annotations

import math

import pytest
import torch

from fokd_pyg.nn.frames import from_agent_frame, rotate_into, rotation_matrix, to_agent_frame


def test_rotation_matrix_quarter_turn() -> None:
    rot = rotation_matrix(torch.tensor([math.pi / 2]))
    assert torch.allclose(rot[0], torch.tensor([[0.0, -1.0], [1.0, 0.0]]), atol=1e-7)


def test_forward_direction_becomes_plus_x() -> None:
    # An agent heading along +y sees its own forward vector as +x and the scene's +x
    # as its right-hand side (-y).
    heading = torch.tensor([math.pi / 2, math.pi / 2])
    vectors = torch.tensor([[0.0, 2.0], [1.0, 0.0]])
    out = to_agent_frame(vectors.unsqueeze(1), heading).squeeze(1)
    assert torch.allclose(out, torch.tensor([[2.0, 0.0], [0.0, -1.0]]), atol=1e-6)


def test_heading_of_the_vector_itself_is_zero_angle() -> None:
    gen = torch.Generator().manual_seed(0)
    v = torch.randn(7, 2, generator=gen)
    heading = torch.atan2(v[:, 1], v[:, 0])
    out = to_agent_frame(v.unsqueeze(1), heading).squeeze(1)
    assert torch.allclose(out[:, 1], torch.zeros(7), atol=1e-5)
    assert torch.allclose(out[:, 0], v.norm(dim=-1), atol=1e-5)


def test_round_trip_keeps_shape_and_input() -> None:
    gen = torch.Generator().manual_seed(1)
    v = torch.randn(5, 6, 30, 2, generator=gen)
    before = v.clone()
    heading = torch.rand(5, generator=gen) * 6 - 3
    out = to_agent_frame(v, heading)
    assert out.shape == v.shape
    assert torch.equal(v, before)
    assert torch.allclose(from_agent_frame(out, heading), v, atol=1e-5)
    # Rotations keep lengths.
    assert torch.allclose(out.norm(dim=-1), v.norm(dim=-1), atol=1e-5)


def test_rotate_into_matches_matrix_form() -> None:
    gen = torch.Generator().manual_seed(2)
    v = torch.randn(9, 2, generator=gen)
    theta = torch.rand(9, generator=gen) * 6 - 3
    expected = torch.bmm(v.unsqueeze(1), rotation_matrix(theta)).squeeze(1)
    assert torch.allclose(rotate_into(v, torch.cos(theta), torch.sin(theta)), expected, atol=1e-6)


@pytest.mark.parametrize(
    ("shape", "heading_shape"), [((4, 3), (4,)), ((4, 2), (4, 1)), ((3, 5, 2), (4,)), ((4,), (4,))]
)
def test_bad_shapes_raise(shape: tuple[int, ...], heading_shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="must be"):
        to_agent_frame(torch.zeros(shape), torch.zeros(heading_shape))
