"""The synthetic town: procedural road networks, lane graphs and simulated traffic.

``SyntheticTown(scenes=1000, seed=0, timing="av1")`` is a :class:`SceneSource`; see
:mod:`fokd_pyg.data.synthetic.town`.
"""

from __future__ import annotations

from fokd_pyg.data.synthetic.town import GENERATOR_VERSION, TIMINGS, SyntheticTown

__all__ = ["GENERATOR_VERSION", "TIMINGS", "SyntheticTown"]
