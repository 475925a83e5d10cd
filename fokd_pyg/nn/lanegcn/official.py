"""Loading the official LaneGCN weights (github.com/uber-research/LaneGCN) into :class:`LaneGCN`.

Key mapping (official -> here; ``{i}``, ``{j}``, ``{k}`` are indices kept as they are):

* ``actor_net.groups.{i}.{j}.`` -> ``actor_net.stages.{i}.{j}.``; in every residual
  block ``bn1`` / ``bn2`` -> ``norm1`` / ``norm2``, ``downsample.0`` / ``.1`` ->
  ``skip_conv`` / ``skip_norm``; ``actor_net.lateral`` and ``actor_net.output`` keep their
  names;
* ``map_net.input.0`` / ``.2`` -> ``map_net.pos_embed.lin1`` / ``.lin2`` and
  ``map_net.seg.*`` -> ``map_net.vec_embed.*`` alike;
* the lane convolutions, ``map_net.fuse.{key}.{i}`` -> ``map_net.conv.layers.{i}`` and
  ``m2m.fuse.{key}.{i}`` -> ``m2m.layers.{i}``: ``ctr`` -> ``conv.root``, and the 14
  relation weights ``pre{s}``, ``suc{s}``, ``left``, ``right`` -> ``conv.weight[r]`` in
  the order of :func:`~fokd_pyg.nn.lanegcn.lane_graph.relation_names`, each *transposed*
  (``nn.Linear`` stores ``[out, in]``, ``RGCNConv`` applies ``x @ W`` with ``W [in, out]``);
  ``norm`` -> ``norm``, ``ctr2`` -> ``out``;
* attention layers ``{a2m,m2a,a2a}.att.{i}`` -> ``{a2m,m2a,a2a}.layers.{i}`` with
  ``dist.0`` / ``dist.2`` -> ``rel_embed.lin1`` / ``.lin2``, ``ctx.0`` / ``ctx.1`` ->
  ``msg_in`` / ``msg_out``, ``agt`` -> ``self_lin``, ``linear`` -> ``out`` (``query``,
  ``norm`` and ``a2m.meta`` keep their names);
* ``pred_net.pred.{k}.0`` / ``.1`` -> ``header.reg_hidden.{k}`` / ``header.reg_out.{k}``;
  ``pred_net.att_dest.dist.0`` / ``.2`` -> ``header.goal.rel_embed.lin1`` / ``.lin2``,
  ``pred_net.att_dest.agt`` -> ``header.goal.fuse``, ``pred_net.cls.0`` / ``.1`` ->
  ``header.goal.hidden`` / ``header.goal.score``;
* a leading ``module.`` (DDP) is removed, and a checkpoint dict with a ``state_dict``
  entry (as the official ``save_ckpt`` writes) is unwrapped.

The two models have the same parameters. A mapless model has no ``map_net`` / ``a2m`` /
``m2m`` / ``m2a``: their official weights are skipped.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from fokd_pyg.nn.lanegcn.lane_graph import relation_names

__all__ = ["LoadResult", "load_official_state_dict", "local_to_official", "official_to_local"]

#: Modules of the map branch (absent from a mapless model).
MAP_MODULES = ("map_net", "a2m", "m2m", "m2a")
_RES = (
    ("bn1", "norm1"),
    ("bn2", "norm2"),
    ("downsample.0", "skip_conv"),
    ("downsample.1", "skip_norm"),
)
_ATT = (
    ("dist.0.", "rel_embed.lin1."),
    ("dist.2.", "rel_embed.lin2."),
    ("ctx.0.", "msg_in."),
    ("ctx.1.", "msg_out."),
    ("agt.", "self_lin."),
    ("linear.", "out."),
)
_FUSE = re.compile(r"^(map_net|m2m)\.fuse\.(\w+?)\.(\d+)\.(.+)$")


class LoadResult(NamedTuple):
    """What :func:`load_official_state_dict` left out (local names).

    Attributes:
        missing_keys: Local keys the official weights did not fill.
        unexpected_keys: Official keys with no local counterpart (mapped names).
        skipped_keys: Official map-branch keys a mapless model has no place for.
    """

    missing_keys: list[str]
    unexpected_keys: list[str]
    skipped_keys: list[str]


def _replace_prefix(key: str, pairs: tuple[tuple[str, str], ...]) -> str:
    for old, new in pairs:
        if key.startswith(old):
            return new + key[len(old) :]
    return key


def _res_block(rest: str) -> str:
    for old, new in _RES:
        if rest.startswith(old + "."):
            return new + rest[len(old) :]
    return rest


def _plain_key(key: str) -> str | None:
    """Local name of an official key outside the lane convolutions (None: unknown)."""
    if m := re.match(r"^actor_net\.groups\.(\d+)\.(\d+)\.(.+)$", key):
        return f"actor_net.stages.{m[1]}.{m[2]}.{_res_block(m[3])}"
    if m := re.match(r"^actor_net\.output\.(.+)$", key):
        return f"actor_net.output.{_res_block(m[1])}"
    if key.startswith("actor_net.lateral."):
        return key
    if m := re.match(r"^map_net\.(input|seg)\.([02])\.(.+)$", key):
        embed = "pos_embed" if m[1] == "input" else "vec_embed"
        return f"map_net.{embed}.{'lin1' if m[2] == '0' else 'lin2'}.{m[3]}"
    if key.startswith("a2m.meta."):
        return key
    if m := re.match(r"^(a2m|m2a|a2a)\.att\.(\d+)\.(.+)$", key):
        return f"{m[1]}.layers.{m[2]}.{_replace_prefix(m[3], _ATT)}"
    if m := re.match(r"^pred_net\.pred\.(\d+)\.([01])\.(.+)$", key):
        return f"header.{'reg_hidden' if m[2] == '0' else 'reg_out'}.{m[1]}.{m[3]}"
    if m := re.match(r"^pred_net\.att_dest\.(.+)$", key):
        return "header.goal." + _replace_prefix(
            m[1],
            (("dist.0.", "rel_embed.lin1."), ("dist.2.", "rel_embed.lin2."), ("agt.", "fuse.")),
        )
    if m := re.match(r"^pred_net\.cls\.([01])\.(.+)$", key):
        return f"header.goal.{'hidden' if m[1] == '0' else 'score'}.{m[2]}"
    return None


def official_to_local(
    state_dict: Mapping[str, Tensor], num_scales: int = 6
) -> tuple[dict[str, Tensor], list[str], dict[str, list[str]]]:
    """Map an official ``state_dict`` onto this package's names.

    Returns:
        ``(mapped, unknown, incomplete)``: the local state dict; official keys that map
        to nothing; for each lane-convolution weight ``conv.weight`` that could not be
        assembled, the official relation keys it lacks.
    """
    relations = relation_names(num_scales)
    mapped: dict[str, Tensor] = {}
    unknown: list[str] = []
    stacks: dict[str, dict[str, Tensor]] = {}
    for key, value in state_dict.items():
        key = key.removeprefix("module.")
        if m := _FUSE.match(key):
            base = f"{m[1]}.conv.layers.{m[3]}" if m[1] == "map_net" else f"m2m.layers.{m[3]}"
            name, rest = m[2], m[4]
            if name == "ctr" and rest == "weight":
                mapped[f"{base}.conv.root"] = value.t().contiguous()
            elif name in relations and rest == "weight":
                stacks.setdefault(f"{base}.conv.weight", {})[name] = value
            elif name == "norm":
                mapped[f"{base}.norm.{rest}"] = value
            elif name == "ctr2":
                mapped[f"{base}.out.{rest}"] = value
            else:
                unknown.append(key)
            continue
        local = _plain_key(key)
        if local is None:
            unknown.append(key)
        else:
            mapped[local] = value
    incomplete: dict[str, list[str]] = {}
    for local, parts in stacks.items():
        absent = [r for r in relations if r not in parts]
        if absent:
            incomplete[local] = absent
            continue
        mapped[local] = torch.stack([parts[r].t() for r in relations]).contiguous()
    return mapped, unknown, incomplete


def _plain_inverse(key: str) -> str:
    """Official name of a local key outside the lane convolutions (inverse of
    :func:`_plain_key`)."""
    if m := re.match(r"^actor_net\.stages\.(\d+)\.(\d+)\.(.+)$", key):
        return f"actor_net.groups.{m[1]}.{m[2]}.{_res_inverse(m[3])}"
    if m := re.match(r"^actor_net\.output\.(.+)$", key):
        return f"actor_net.output.{_res_inverse(m[1])}"
    if m := re.match(r"^map_net\.(pos_embed|vec_embed)\.(lin1|lin2)\.(.+)$", key):
        embed = "input" if m[1] == "pos_embed" else "seg"
        return f"map_net.{embed}.{'0' if m[2] == 'lin1' else '2'}.{m[3]}"
    if m := re.match(r"^(a2m|m2a|a2a)\.layers\.(\d+)\.(.+)$", key):
        inverse = tuple((new, old) for old, new in _ATT)
        return f"{m[1]}.att.{m[2]}.{_replace_prefix(m[3], inverse)}"
    if m := re.match(r"^header\.(reg_hidden|reg_out)\.(\d+)\.(.+)$", key):
        return f"pred_net.pred.{m[2]}.{'0' if m[1] == 'reg_hidden' else '1'}.{m[3]}"
    if m := re.match(r"^header\.goal\.(hidden|score)\.(.+)$", key):
        return f"pred_net.cls.{'0' if m[1] == 'hidden' else '1'}.{m[2]}"
    if m := re.match(r"^header\.goal\.(.+)$", key):
        return "pred_net.att_dest." + _replace_prefix(
            m[1],
            (("rel_embed.lin1.", "dist.0."), ("rel_embed.lin2.", "dist.2."), ("fuse.", "agt.")),
        )
    return key


def _res_inverse(rest: str) -> str:
    for old, new in _RES:
        if rest.startswith(new + "."):
            return old + rest[len(new) :]
    return rest


def local_to_official(state_dict: Mapping[str, Tensor], num_scales: int = 6) -> dict[str, Tensor]:
    """The official ``state_dict`` of a :class:`~fokd_pyg.nn.lanegcn.LaneGCN` state dict
    (inverse of :func:`official_to_local`)."""
    relations = relation_names(num_scales)
    out: dict[str, Tensor] = {}
    for key, value in state_dict.items():
        m = re.match(r"^(map_net\.conv|m2m)\.layers\.(\d+)\.(.+)$", key)
        if m is None:
            out[_plain_inverse(key)] = value
            continue
        fuse = f"{m[1].split('.')[0]}.fuse"
        i, rest = m[2], m[3]
        if rest == "conv.root":
            out[f"{fuse}.ctr.{i}.weight"] = value.t().contiguous()
        elif rest == "conv.weight":
            for r, name in enumerate(relations):
                out[f"{fuse}.{name}.{i}.weight"] = value[r].t().contiguous()
        elif rest.startswith("norm."):
            out[f"{fuse}.norm.{i}.{rest[len('norm.') :]}"] = value
        else:
            out[f"{fuse}.ctr2.{i}.{rest.removeprefix('out.')}"] = value
    return out


def load_official_state_dict(
    model: nn.Module, state_dict: Mapping[str, Any], strict: bool = True
) -> LoadResult:
    """Copy an official LaneGCN ``state_dict`` (or checkpoint) into ``model``.

    Args:
        model: A :class:`~fokd_pyg.nn.lanegcn.LaneGCN` (teacher, or mapless student:
            the map branch's weights are then skipped).
        state_dict: Official keys -> tensors, or a checkpoint with a ``state_dict`` entry.
        strict: Raise when a key of ``model`` is not filled, or an official key has no
            place in it.

    Returns:
        The :class:`LoadResult`.

    Raises:
        RuntimeError: ``strict`` and keys are missing or unexpected (names listed).
    """
    if "state_dict" in state_dict and isinstance(state_dict["state_dict"], Mapping):
        state_dict = state_dict["state_dict"]
    num_scales = getattr(model, "num_scales", 6)
    mapped, unknown, incomplete = official_to_local(state_dict, num_scales)
    own = model.state_dict()
    skipped = [k for k in mapped if k.split(".")[0] in MAP_MODULES and k not in own]
    for key in skipped:
        del mapped[key]
    incomplete = {
        k: v for k, v in incomplete.items() if k.split(".")[0] not in MAP_MODULES or k in own
    }
    unexpected = unknown + [k for k in mapped if k not in own]
    missing = [k for k in own if k not in mapped]
    if strict and (missing or unexpected):
        details = [f"missing {missing}"] if missing else []
        details += [f"unexpected {unexpected}"] if unexpected else []
        details += [f"{k} lacks official relations {v}" for k, v in incomplete.items()]
        raise RuntimeError("official LaneGCN state_dict does not fit: " + "; ".join(details))
    model.load_state_dict({k: v for k, v in mapped.items() if k in own}, strict=False)
    return LoadResult(missing, unexpected, skipped)
