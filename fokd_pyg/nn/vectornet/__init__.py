"""VectorNet on PyG: the map-based teacher and its mapless student (``input="mapless"``).

Polyline subgraphs, a global graph with one joint softmax over agent and map polylines
split into FOKD's equivalent agent / map features, and a ``K``-mode Gaussian decoder.
"""

from __future__ import annotations

from fokd_pyg.nn.vectornet.model import VectorNet

__all__ = ["VectorNet"]
