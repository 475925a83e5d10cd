"""VectorNet on PyG: the map-based teacher and its mapless student (``map_source="proxy"``).

Polyline subgraphs, a global graph with one joint softmax over agent and map polylines
split into FOKD's equivalent agent / map features, and a ``K``-mode Gaussian decoder.
"""

from __future__ import annotations

from fokd_pyg.nn.vectornet.model import MAP_SOURCES, VectorNet

__all__ = ["MAP_SOURCES", "VectorNet"]
