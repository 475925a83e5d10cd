"""Parity with the official DenseTNT (Tsinghua-MARS-Lab/DenseTNT, branch main, commit
a0e3b8a): shared random weights, batch size 1, ``official_padding=True``, on two synthetic
and two real Argoverse 1 mini val scenes.

The official Argoverse 1 model is built with the README's options, our weights are
copied into the modules it runs, and both read the same vectors, lanes and sparse goals
(ours, handed to the official code as its ``mapping``): the subgraph features, the lane
features twice (subgraph, A2L), the global feature, the lane, sparse and dense goal
log-probabilities, the dense goals, the completion from the true goal and the training
loss must agree; the encoder is compared in float64 too, where rounding cannot hide a
difference. With the norms' scales and shifts random as well (a wrong norm key would then
show), the continuous outputs are compared again; not the dense goal set there, since the
150 best sparse goals then have near-ties at the cut (scores 1e-5 apart, the float32
agreement) and either side may keep the other goal.

Needs the official sources: ``$DENSETNT_OFFICIAL`` (a checkout, its ``src`` folder
inside) or the mirror the ``fetch`` tool writes; skipped without them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from fokd_pyg.data.registry import open_source
from fokd_pyg.graph import SceneGraph, build_graph
from fokd_pyg.nn.densetnt import DenseTNT
from fokd_pyg.nn.densetnt.goals import sparse_goals
from fokd_pyg.nn.densetnt.vectors import agent_vectors, focal_frame, lane_vectors
from fokd_pyg.nn.frames import rotate_into

pytestmark = pytest.mark.slow

COMMIT = "a0e3b8a"
MIRROR = Path("/work/.mirror/Tsinghua-MARS-Lab+DenseTNT/repo")
FILES = (
    "modeling/vectornet.py",
    "modeling/decoder.py",
    "modeling/lib.py",
    "utils.py",
    "structs.py",
)
OPTIONS = (
    "semantic_lane direction l1_loss goals_2D enhance_global_graph subdivide goal_scoring "
    "laneGCN point_sub_graph lane_scoring complete_traj complete_traj-3"
).split()


def _official_src(tmp: Path) -> Path:
    given = os.environ.get("DENSETNT_OFFICIAL")
    if given:
        return Path(given) / "src"
    if not MIRROR.is_dir():
        pytest.skip("the official DenseTNT sources are not here (set $DENSETNT_OFFICIAL)")
    src = tmp / "src"
    for name in FILES:
        shown = subprocess.run(
            ["git", "--git-dir", str(MIRROR), "show", f"{COMMIT}:src/{name}"],
            capture_output=True,
            text=True,
        )
        if shown.returncode:
            pytest.skip(f"the mirror has no {COMMIT}:src/{name}")
        text = shown.stdout
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_text(text)
    return src


@pytest.fixture(scope="module")
def official(tmp_path_factory: pytest.TempPathFactory) -> Iterator[types.SimpleNamespace]:
    """The official modules, imported with ``utils_cython`` stubbed (only its set
    predictor and goal search use it)."""
    pytest.importorskip("matplotlib")
    src = _official_src(tmp_path_factory.mktemp("densetnt"))
    names = ("utils", "structs", "utils_cython", "modeling")
    saved = {
        k: sys.modules.pop(k)
        for k in list(sys.modules)
        if k in names or k.startswith("modeling.")  # other official codes have a utils
    }
    sys.modules["utils_cython"] = types.ModuleType("utils_cython")
    sys.path.insert(0, str(src))
    try:
        import modeling.vectornet as vectornet
        import utils
    finally:
        sys.path.remove(str(src))
    args = types.SimpleNamespace(
        hidden_size=128,
        sub_graph_depth=3,
        future_frame_num=30,
        mode_num=6,
        other_params=dict.fromkeys(OPTIONS, True),
        argoverse=True,
        do_train=True,
        do_eval=False,
        do_test=False,
        visualize=False,
        attention_decay=False,
        nms_threshold=None,
    )
    utils.args = args
    yield types.SimpleNamespace(vectornet=vectornet, utils=utils, args=args)
    for key in [k for k in sys.modules if k in names or k.startswith("modeling.")]:
        del sys.modules[key]
    sys.modules.update(saved)


def _official_name(name: str) -> str:
    """Our parameter name -> the official one."""
    name = name.removeprefix("encoder.").replace(".norms.", ".layers_2.")
    for head, theirs in ((0, "global_graph"), (1, "global_graph2")):
        for ours, full in (("q", "query"), ("k", "key"), ("v", "value")):
            name = name.replace(
                f"global_graph.heads.{head}.lin_{ours}.", f"global_graph.{theirs}.{full}."
            )
    parts = name.split(".")
    if len(parts) > 2 and parts[-2] in ("0", "1") and parts[-3] not in ("layers", "layers_2"):
        parts[-2] = "linear" if parts[-2] == "0" else "layer_norm"  # Sequential -> MLP
    return ".".join(parts)


def _mapping(model: DenseTNT, graph: SceneGraph) -> tuple[dict, list[int]]:
    """The official ``mapping`` of one scene, from our own vectors, lanes and goals;
    and the order of our agents in it (focal first)."""
    frame = focal_frame(graph)
    agents = agent_vectors(graph, frame, 128)
    lanes = lane_vectors(graph, frame, 128, 9, model.encoder.map_range)
    focal = int(graph["agent"].focal_index)
    order = [focal] + [n for n in range(graph["agent"].num_nodes) if n != focal]
    rows, spans = [], []
    for n in order:
        part = agents.features[agents.polyline == n]
        spans.append(
            slice(sum(r.shape[0] for r in rows), sum(r.shape[0] for r in rows) + part.shape[0])
        )
        rows.append(part)
    for p in range(lanes.num_polylines):
        part = lanes.features[lanes.polyline == p]
        start = sum(r.shape[0] for r in rows)
        spans.append(slice(start, start + part.shape[0]))
        rows.append(part)
    polygons = [lanes.points[p][lanes.point_mask[p]].numpy() for p in range(lanes.num_polylines)]
    goals, _ = sparse_goals(lanes.points, lanes.point_mask, lanes.batch)
    cos, sin = torch.cos(frame[1]).expand(30), torch.sin(frame[1]).expand(30)
    labels = rotate_into(graph["agent"].y[focal], cos, sin).numpy()
    label = labels[-1]
    stage_one = int(np.argmin([np.min(np.linalg.norm(p - label, axis=1)) for p in polygons]))
    mapping = {
        "matrix": torch.cat(rows).numpy().astype(np.float64),
        "polyline_spans": spans,
        "map_start_polyline_idx": len(order),
        "labels": labels.astype(np.float64),
        "labels_is_valid": np.ones(30, dtype=np.int64),
        "goals_2D": goals.numpy().astype(np.float64),
        "polygons": polygons,
        "stage_one_label": stage_one,
        "cent_x": 0.0,
        "cent_y": 0.0,
        "angle": 0.0,
        "file_name": str(graph.scene_id),
    }
    return mapping, order


def test_parameter_count_of_the_official_model(official: types.SimpleNamespace) -> None:
    torch.manual_seed(0)
    model = official.vectornet.VectorNet(official.args)
    assert sum(p.numel() for p in model.parameters()) == 1_052_225


@pytest.fixture(scope="module")
def av1_graphs() -> list[SceneGraph]:
    """Two real Argoverse 1 mini val scenes whose focal agent is observed to the end."""
    try:
        source = open_source("av1-mini:val", lane_edges=False)
        len(source)
    except FileNotFoundError as exc:
        pytest.skip(f"Argoverse 1 mini val not found ({exc})")
    out = []
    for i in range(len(source)):
        graph = build_graph(source[i])
        focal = int(graph["agent"].focal_index)
        if bool((~graph["agent"].padding_mask[focal, 20:]).all()):
            out.append(graph)
        if len(out) == 2:
            return out
    pytest.skip("no two val scenes with a fully observed focal future")


def _recorded(module: torch.nn.Module, store: list[torch.Tensor]) -> None:
    module.register_forward_hook(lambda m, i, o: store.append(o.detach().clone()))


def _recording(score: Any, store: list[tuple[torch.Tensor, torch.Tensor]]) -> Any:
    """``score(goals, *args)`` that also appends ``(goals, scores)`` to ``store``."""

    def wrapped(goals: torch.Tensor, *args: Any) -> torch.Tensor:
        scores = score(goals, *args)
        store.append((goals.detach().clone(), scores.detach().clone()))
        return scores

    return wrapped


def _completions(
    theirs: torch.nn.Module, ours: DenseTNT
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """The completion decoders' outputs of every forward from now on: official, ours."""
    theirs_out: list[torch.Tensor] = []
    ours_out: list[torch.Tensor] = []
    _recorded(theirs.decoder.complete_traj_decoder, theirs_out)
    _recorded(ours.decoder.complete_traj_decoder, ours_out)
    return theirs_out, ours_out


def _official_lane_scores(theirs: torch.nn.Module) -> list[torch.Tensor]:
    """The official lane log-probabilities of every forward from now on."""
    store: list[torch.Tensor] = []
    theirs.decoder.stage_one_decoder.register_forward_hook(
        lambda m, i, o: store.append(torch.log_softmax(o.detach().squeeze(-1), -1))
    )
    return store


SCENES = ["synthetic-0", "synthetic-1", "av1-mini-0", "av1-mini-1"]


def _scene(request: pytest.FixtureRequest, where: str) -> SceneGraph:
    kind, index = where.rsplit("-", 1)
    return request.getfixturevalue("graphs" if kind == "synthetic" else "av1_graphs")[int(index)]


def _shared_models(
    official: types.SimpleNamespace, random_norms: bool = False
) -> tuple[DenseTNT, torch.nn.Module]:
    """Ours (``official_padding=True``) and the official model with our random weights
    (the ``LayerNorm`` scales and shifts too with ``random_norms``; else 1 and 0)."""
    torch.manual_seed(0)
    ours = DenseTNT(official_padding=True).train()
    if random_norms:
        with torch.no_grad():
            for module in ours.modules():
                if isinstance(module, torch.nn.LayerNorm):
                    module.weight.uniform_(0.5, 1.5)
                    module.bias.uniform_(-0.2, 0.2)
    theirs = official.vectornet.VectorNet(official.args).train()
    state = theirs.state_dict()
    for name, value in ours.state_dict().items():
        key = _official_name(name)
        assert key in state and state[key].shape == value.shape, (name, key)
        state[key] = value.clone()
    theirs.load_state_dict(state)
    return ours, theirs


@pytest.mark.parametrize("where", SCENES)
def test_subgraph_parity_in_float64(
    official: types.SimpleNamespace, request: pytest.FixtureRequest, where: str
) -> None:
    graph = _scene(request, where).clone()
    for store in graph.stores:
        for key, value in list(store.items()):
            if isinstance(value, torch.Tensor) and value.is_floating_point():
                store[key] = value.double()
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # the official code makes its own tensors
    try:
        ours, theirs = (m.double() for m in _shared_models(official))
        mapping, order = _mapping(ours, graph)
        with torch.no_grad():
            elements, lane_states = theirs.forward_encode_sub_graph(
                [mapping], [mapping["matrix"]], [mapping["polyline_spans"]], torch.device("cpu"), 1
            )
            enc = ours._run(graph)[1]
    finally:
        torch.set_default_dtype(default)
    n = len(order)
    assert elements[0].dtype == enc.lane.dtype == torch.float64
    assert torch.allclose(elements[0][:n], enc.agent[order], atol=1e-12, rtol=0)
    assert torch.allclose(elements[0][n:], enc.lane, atol=1e-12, rtol=0)
    assert torch.allclose(lane_states[0], enc.lane_states, atol=1e-12, rtol=0)


@pytest.mark.parametrize("where", SCENES)
def test_parity_at_batch_size_one(
    official: types.SimpleNamespace, request: pytest.FixtureRequest, where: str
) -> None:
    graph = _scene(request, where)
    assert bool((~graph["agent"].padding_mask[int(graph["agent"].focal_index), 20:]).all())
    ours, theirs = _shared_models(official)

    mapping, order = _mapping(ours, graph)
    device = torch.device("cpu")
    calls: list[tuple[torch.Tensor, torch.Tensor]] = []
    theirs.decoder.get_scores = _recording(theirs.decoder.get_scores, calls)
    lane_scores = _official_lane_scores(theirs)
    with torch.no_grad():
        matrix, spans = [mapping["matrix"]], [mapping["polyline_spans"]]
        elements, lane_states = theirs.forward_encode_sub_graph([mapping], matrix, spans, device, 1)
        out, enc, scenes, _ = ours._run(graph)
    n = len(order)
    assert torch.allclose(elements[0][:n], enc.agent[order], atol=1e-5)
    # One AV1 mini lane (3 vectors, padded to 20) differs by 7e-5 in float32: rounding,
    # which the padded rows amplify; in float64 the two agree to 1e-14 (the test below).
    assert torch.allclose(elements[0][n:], enc.lane, atol=1e-4, rtol=0)
    assert torch.allclose(lane_states[0], enc.lane_states, atol=1e-5)
    with torch.no_grad():
        inputs, _ = official.utils.merge_tensors(elements, device)
        hidden = theirs.global_graph(inputs, torch.ones(1, inputs.shape[1], inputs.shape[1]))
    assert torch.allclose(hidden[0, :n], enc.graph.global_feature[order], atol=1e-5)

    calls.clear()
    lane_scores.clear()
    ours_calls: list[tuple[torch.Tensor, torch.Tensor]] = []
    ours.decoder.goal_log_prob = _recording(ours.decoder.goal_log_prob, ours_calls)  # type: ignore[method-assign]
    theirs_completion, ours_completion = _completions(theirs, ours)
    loss, _, _ = theirs([mapping], device)
    ours_loss = ours.training_loss(graph)["loss"]
    scene = scenes[0]
    assert scene is not None
    assert torch.allclose(lane_scores[0], scene.lane_log_prob, atol=1e-5, rtol=0)
    (sparse_goals_, sparse_lp), (dense, dense_lp) = calls
    (our_sparse, our_sparse_lp), (our_dense, _) = ours_calls
    assert torch.equal(sparse_goals_.float(), our_sparse)  # the official scored ours
    assert torch.allclose(sparse_lp, our_sparse_lp, atol=1e-5, rtol=0)
    assert dense.shape == scene.goals.shape and torch.equal(dense.float(), scene.goals)
    assert torch.equal(our_dense, scene.goals)
    assert torch.allclose(dense_lp, scene.goal_log_prob, atol=1e-5, rtol=0)
    # The official training completes only the true goal; ours also completes the K
    # predicted goals first (the forward), then the true goal (the loss).
    (theirs_traj,), ours_traj = theirs_completion, ours_completion[-1]
    assert torch.allclose(theirs_traj.reshape(-1), ours_traj.reshape(-1), atol=1e-5, rtol=0)
    assert loss.item() == pytest.approx(ours_loss.item(), rel=1e-5, abs=1e-5)

    clean = DenseTNT().train()  # the clean padding is another function of the weights
    clean.load_state_dict(ours.state_dict())
    with torch.no_grad():
        clean_enc = clean._run(graph)[1]
    assert not torch.allclose(elements[0][n:], clean_enc.lane, atol=1e-2)


@pytest.mark.parametrize("where", SCENES)
def test_parity_with_random_norm_parameters(
    official: types.SimpleNamespace, request: pytest.FixtureRequest, where: str
) -> None:
    graph = _scene(request, where)
    ours, theirs = _shared_models(official, random_norms=True)
    mapping, order = _mapping(ours, graph)
    device = torch.device("cpu")
    sparse_scores: list[tuple[torch.Tensor, torch.Tensor]] = []
    theirs.decoder.get_scores = _recording(theirs.decoder.get_scores, sparse_scores)
    lane_scores = _official_lane_scores(theirs)
    ours_sparse: list[tuple[torch.Tensor, torch.Tensor]] = []
    ours.decoder.goal_log_prob = _recording(ours.decoder.goal_log_prob, ours_sparse)  # type: ignore[method-assign]
    theirs_completion, ours_completion = _completions(theirs, ours)
    with torch.no_grad():
        matrix, spans = [mapping["matrix"]], [mapping["polyline_spans"]]
        elements, lane_states = theirs.forward_encode_sub_graph([mapping], matrix, spans, device, 1)
        inputs, _ = official.utils.merge_tensors(elements, device)
        hidden = theirs.global_graph(inputs, torch.ones(1, inputs.shape[1], inputs.shape[1]))
        theirs([mapping], device)
        _, enc, scenes, _ = ours._run(graph)
        ours.training_loss(graph)
    n = len(order)
    assert torch.allclose(elements[0][:n], enc.agent[order], atol=1e-5)
    assert torch.allclose(elements[0][n:], enc.lane, atol=1e-4, rtol=0)
    assert torch.allclose(lane_states[0], enc.lane_states, atol=1e-5)
    assert torch.allclose(hidden[0, :n], enc.graph.global_feature[order], atol=1e-5)
    scene = scenes[0]
    assert scene is not None
    assert torch.allclose(lane_scores[0], scene.lane_log_prob, atol=1e-5, rtol=0)
    assert torch.equal(sparse_scores[0][0].float(), ours_sparse[0][0])  # the same goals
    assert torch.allclose(sparse_scores[0][1], ours_sparse[0][1], atol=1e-5, rtol=0)
    (theirs_traj,), ours_traj = theirs_completion, ours_completion[-1]
    assert torch.allclose(theirs_traj.reshape(-1), ours_traj.reshape(-1), atol=1e-5, rtol=0)
