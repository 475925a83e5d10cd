"""DenseTNT's polyline subgraph two ways: the dense per-polyline kernel the library uses
against the same attention as a PyG ``MessagePassing`` over the complete graph inside
each polyline, on the polylines of real batches.

DenseTNT's subgraph lets every vector of a polyline attend (2 heads) to every vector of
the same polyline, three times, then max-pools. :class:`~fokd_pyg.nn.densetnt.subgraph.
PolylineSubgraph` pads the polylines of a batch to ``[P, L_max, D]`` and runs batched
matrix products with a mask; :class:`EdgeAttention` here computes the same scores per
edge (all ``n^2`` ordered pairs of an ``n``-vector polyline, self-pairs included), a
softmax over each vector's incoming edges (:func:`torch_geometric.utils.softmax`) and a
sum of weighted values, with the kernel's own weights. Both are timed, forward and
backward, on the agent and lane polylines of batches of 32 Argoverse 1 mini scenes
(clean padding, the default), interleaved, after a check that they agree.

    python benchmarks/densetnt_subgraph_kernels.py    # about 1 min

Writes ``benchmarks/results/densetnt_subgraph_kernels.json``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch
from results_file import provenance, write_json
from torch import Tensor
from torch_geometric.loader import DataLoader
from torch_geometric.nn import MessagePassing
from torch_geometric.utils import scatter, softmax

from fokd_pyg.nn.densetnt import DenseTNT
from fokd_pyg.nn.densetnt.layers import DenseAttention
from fokd_pyg.nn.densetnt.subgraph import PolylineSubgraph
from fokd_pyg.nn.densetnt.vectors import agent_vectors, focal_frame, lane_vectors
from fokd_pyg.training import TrainConfig, load_dataset

RESULTS = Path(__file__).resolve().parent / "results" / "densetnt_subgraph_kernels.json"


class EdgeAttention(MessagePassing):
    """The multi-head attention of a :class:`DenseAttention` as messages along edges:
    ``[V, D]`` -> ``[V, D]``, each target attending to its sources."""

    def __init__(self, attention: DenseAttention) -> None:
        super().__init__(aggr="add", node_dim=0)
        self.attention = attention
        self.heads, self.head_dim = attention.num_heads, attention.head_dim

    def forward(self, x: Tensor, edge_index: Tensor) -> Tensor:
        shape = (-1, self.heads, self.head_dim)
        att = self.attention
        query = (att.query(x) / math.sqrt(self.head_dim)).view(shape)
        key, value = att.key(x).view(shape), att.value(x).view(shape)
        out = self.propagate(edge_index, query=query, key=key, value=value)
        return out.reshape(x.shape[0], -1)

    def message(
        self, query_i: Tensor, key_j: Tensor, value_j: Tensor, index: Tensor, size_i: int | None
    ) -> Tensor:
        alpha = softmax((query_i * key_j).sum(-1), index, num_nodes=size_i)  # [E, H]
        return value_j * alpha.unsqueeze(-1)


def edge_subgraph(module: PolylineSubgraph, vectors: Tensor, polyline: Tensor, edges: Tensor,
                  num_polylines: int) -> Tensor:  # fmt: skip
    """``module``'s function with its attention as messages: ``[P, D]``."""
    h = module.layer_0_again(module.layer_0(vectors))
    for attention, norm in zip(module.layers, module.norms, strict=True):
        h = norm(torch.relu(EdgeAttention(attention)(h, edges)) + h)
    return scatter(h, polyline, 0, dim_size=num_polylines, reduce="max")


def complete_edges(polyline: Tensor) -> Tensor:
    """``[2, E]`` every ordered pair (self-pairs included) of vectors of one polyline;
    ``polyline [V]`` non-decreasing."""
    counts = torch.bincount(polyline)
    start = torch.cumsum(counts, 0) - counts
    per_vector = counts[polyline]  # each target's number of sources
    target = torch.repeat_interleave(torch.arange(polyline.numel()), per_vector)
    first = torch.cumsum(per_vector, 0) - per_vector
    offset = torch.arange(target.numel()) - torch.repeat_interleave(first, per_vector)
    source = start[polyline[target]] + offset
    return torch.stack([source, target])


def polylines(model: DenseTNT, batch: Any) -> tuple[Tensor, Tensor, int]:
    """The agent and lane vectors of ``batch`` as the encoder feeds its subgraph."""
    frame = focal_frame(batch)
    enc = model.encoder
    groups = [
        agent_vectors(batch, frame, enc.dim),
        lane_vectors(batch, frame, enc.dim, enc.max_lane_segments, enc.map_range),
    ]
    sizes = [g.num_polylines for g in groups]
    vectors = torch.cat([g.features for g in groups])
    polyline = torch.cat([groups[0].polyline, groups[1].polyline + sizes[0]])
    return vectors, polyline, sum(sizes)


def timed(fn: Any) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="av1-mini:train")
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = TrainConfig(data=args.data, backbone="densetnt")
    dataset = load_dataset(args.data, config, limit=32 * args.batches, progress=False)
    torch.manual_seed(0)
    model = DenseTNT().train()
    module = model.encoder.point_level_sub_graph
    inputs = [polylines(model, b) for b in DataLoader(dataset, batch_size=32)]
    edges = [complete_edges(p) for _, p, _ in inputs]

    def dense(i: int) -> Tensor:
        vectors, polyline, num = inputs[i]
        return module(vectors, polyline, num)

    def by_edges(i: int) -> Tensor:
        vectors, polyline, num = inputs[i]
        return edge_subgraph(module, vectors, polyline, edges[i], num)

    with torch.no_grad():
        difference = max(float((dense(i) - by_edges(i)).abs().max()) for i in range(len(inputs)))
    if difference > 1e-4:
        sys.exit(f"the two kernels disagree by {difference:.2e}")

    def step(fn: Any, i: int) -> None:
        module.zero_grad(set_to_none=True)
        fn(i).sum().backward()

    times: dict[str, list[float]] = {"dense": [], "message_passing": []}
    for fn in (dense, by_edges):
        step(fn, 0)  # warm-up
    for _ in range(args.repeats):
        for name, fn in (("dense", dense), ("message_passing", by_edges)):
            times[name].append(sum(timed(lambda f=fn, i=i: step(f, i)) for i in range(len(inputs))))
    median = {k: statistics.median(v) / len(inputs) for k, v in times.items()}
    vectors = sum(v.shape[0] for v, _, _ in inputs) / len(inputs)
    polys = sum(n for _, _, n in inputs) / len(inputs)
    result = {
        **provenance(),
        "what": "forward + backward of DenseTNT's 3-layer polyline subgraph on the agent and "
        "lane polylines of batches of 32 scenes: the dense per-polyline kernel against the "
        "same attention as MessagePassing over the complete graph of each polyline",
        "threads": args.threads,
        "batches": len(inputs),
        "per_batch": {
            "vectors": vectors,
            "polylines": polys,
            "edges": sum(e.shape[1] for e in edges) / len(edges),
        },  # fmt: skip
        "max_abs_difference": difference,
        "seconds_per_batch": times,
        "median_seconds_per_batch": median,
        "message_passing_over_dense": median["message_passing"] / median["dense"],
    }
    print(
        f"{polys:.0f} polylines, {vectors:.0f} vectors per batch; outputs agree to "
        f"{difference:.1e}; forward + backward per batch: dense {median['dense'] * 1e3:.0f} ms, "
        f"message passing {median['message_passing'] * 1e3:.0f} ms "
        f"({result['message_passing_over_dense']:.2f}x the dense kernel's time)"
    )
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
