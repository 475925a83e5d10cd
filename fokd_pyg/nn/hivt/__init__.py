"""HiVT on PyG: the map-based teacher and its mapless student (``input="mapless"``)."""

from __future__ import annotations

from fokd_pyg.nn.hivt.model import HiVT
from fokd_pyg.nn.hivt.official import load_official_state_dict

__all__ = ["HiVT", "load_official_state_dict"]
