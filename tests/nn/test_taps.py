from __future__ import annotations

import pytest
import torch
from torch import Tensor, nn

from fokd_pyg.nn.taps import Tap, TapRecord, TapRecorder, find_taps


class _Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 4)
        self.tap_agent = Tap("agent")
        self.tap_map = Tap("map")

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        h = self.tap_agent(self.lin(x), mask)
        h = self.tap_map(h * 2.0, mask=mask)
        return h.sum()


def _inputs() -> tuple[Tensor, Tensor]:
    gen = torch.Generator().manual_seed(0)
    return torch.randn(5, 3, generator=gen), torch.tensor([True, False, True, True, False])


def test_tap_is_identity_without_recorder() -> None:
    tap = Tap("agent")
    x = torch.randn(3, 2, requires_grad=True)
    assert tap(x) is x
    assert tap(x, torch.ones(3, dtype=torch.bool)) is x
    assert "agent" in repr(tap)


def test_recorder_collects_values_and_masks_positional_or_keyword() -> None:
    net = _Net()
    x, mask = _inputs()
    with TapRecorder(net) as taps:
        net(x, mask)
    assert set(taps) == {"agent", "map"}
    expected = net.lin(x)
    assert torch.allclose(taps["agent"].value, expected)
    assert torch.allclose(taps["map"].value, 2 * expected)
    for name in ("agent", "map"):
        assert torch.equal(taps[name].mask, mask)
        assert taps[name].masked().shape == (3, 4)


def test_recorder_removes_hooks_and_does_not_change_output() -> None:
    net = _Net()
    x, mask = _inputs()
    plain = net(x, mask)
    with TapRecorder(net) as taps:
        recorded = net(x, mask)
    assert torch.equal(plain, recorded)
    taps.clear()
    net(x, mask)
    assert taps == {}
    assert not net.tap_agent._forward_hooks


def test_detach_and_attached_records() -> None:
    net = _Net()
    x, mask = _inputs()
    with TapRecorder(net, detach=True) as taps:
        net(x, mask)
    assert taps["agent"].value.grad_fn is None
    with TapRecorder(net) as taps:
        out = net(x, mask)
    assert taps["agent"].value.grad_fn is not None
    # A feature loss on the attached tap reaches the weights.
    taps["agent"].value.sum().backward()
    assert net.lin.weight.grad is not None
    del out


def test_names_filter_and_unknown_name() -> None:
    net = _Net()
    x, mask = _inputs()
    with TapRecorder(net, names=["map"]) as taps:
        net(x, mask)
    assert set(taps) == {"map"}
    with pytest.raises(KeyError, match="nope"):
        TapRecorder(net, names=["nope"])


def test_duplicate_names_and_double_fire_are_errors() -> None:
    net = _Net()
    net.tap_map.name = "agent"
    with pytest.raises(ValueError, match="two taps named 'agent'"):
        find_taps(net)

    class Twice(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.tap = Tap("agent")

        def forward(self, x: Tensor) -> Tensor:
            return self.tap(self.tap(x))

    model = Twice()
    with pytest.raises(RuntimeError, match="fired twice"):
        with TapRecorder(model):
            model(torch.zeros(2, 2))
    assert not model.tap._forward_hooks


def test_tap_record_masked_without_mask() -> None:
    value = torch.arange(6.0).view(3, 2)
    assert torch.equal(TapRecord(value).masked(), value)
