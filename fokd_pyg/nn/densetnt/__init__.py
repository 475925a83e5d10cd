"""DenseTNT on PyG: the goal-based, map-based teacher and its mapless student.

DenseTNT (Gu et al., ICCV 2021): polyline subgraphs, agent-to-lane fusion and a two-head
global graph (split per head into FOKD's equivalent agent / map features), then lane
scoring, sparse and dense goals, a ``K``-goal set chosen by stochastic optimisation and
trajectory completion (:class:`DenseTNT`). The mapless student keeps the encoder without
lanes and decodes ``K`` Gaussian modes (:class:`MaplessDenseTNT`).
:class:`DenseTNTBackbone` is the registry's entry, building either.
"""

from __future__ import annotations

from fokd_pyg.nn.densetnt.model import DenseTNT
from fokd_pyg.nn.densetnt.student import DenseTNTBackbone, MaplessDenseTNT

__all__ = ["DenseTNT", "DenseTNTBackbone", "MaplessDenseTNT"]
