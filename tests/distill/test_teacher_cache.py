"""Tests for fokd_pyg/distill/teacher_cache.py: cached teacher == live teacher (goal-based
teachers included), validation, and the memory-mapped cache."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch.utils.data import Subset
from torch_geometric.loader import DataLoader

from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source
from fokd_pyg.distill.distiller import Distiller
from fokd_pyg.distill.goal_heatmap import GoalHeatmapDistillation, top_goals
from fokd_pyg.distill.teacher_cache import (
    TeacherAnnotated,
    TeacherCache,
    build_teacher_cache,
    graph_cache_mmap,
    teacher_outputs_from_batch,
)
from fokd_pyg.nn.densetnt import DenseTNT, MaplessDenseTNT
from fokd_pyg.nn.track_mlp import TrackMLP

TAPS = ["agent", "map", "fusion"]


@pytest.fixture()
def dataset(tmp_path: Path, scene_folder: Callable[..., str]) -> SceneGraphDataset:
    spec = scene_folder(tmp_path / "scenes", 10, agents=4)
    return SceneGraphDataset(open_source(spec), tmp_path / "cache", progress=False)


def _pair() -> tuple[TrackMLP, TrackMLP]:
    torch.manual_seed(0)
    return TrackMLP("map", embed_dim=16), TrackMLP("mapless", embed_dim=16)


def test_cached_and_live_teacher_give_the_same_losses(dataset, tmp_path: Path) -> None:
    teacher, student = _pair()
    example = next(iter(DataLoader(dataset, batch_size=4)))
    distiller = Distiller.from_example(teacher, student, example, feature_taps=TAPS)
    key = {"teacher": "t", "data": "d"}
    cache = build_teacher_cache(teacher, dataset, TAPS, tmp_path / "t.pt", key, progress=False)
    annotated = TeacherAnnotated(dataset, cache)
    live_batch = next(iter(DataLoader(dataset, batch_size=5, shuffle=False)))
    cached_batch = next(iter(DataLoader(annotated, batch_size=5, shuffle=False)))
    distiller.train()
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(1)
    live = distiller(live_batch, 0, generator=gen)
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(1)
    cached = distiller(
        cached_batch, 0, teacher_outputs_from_batch(cached_batch, TAPS), generator=gen
    )
    assert set(live) == set(cached)
    for name, value in live.items():
        torch.testing.assert_close(cached[name], value, rtol=2e-3, atol=2e-3, msg=name)
    # the student's inputs are untouched by the annotation
    torch.testing.assert_close(cached_batch["agent"].x, live_batch["agent"].x)


def test_cache_is_reused_and_rebuilt_when_corrupt_or_stale(dataset, tmp_path: Path) -> None:
    teacher, _ = _pair()
    path = tmp_path / "t.pt"
    first = build_teacher_cache(teacher, dataset, TAPS, path, {"k": 1}, progress=False)
    assert first.fields["tap/agent"].dtype == torch.float16
    assert first.fields["mask/agent"].dtype == torch.bool
    assert len(first) == len(dataset)
    rows = first.rows(3)
    assert rows["out/loc"].shape == (dataset[3]["agent"].num_nodes, 6, 30, 2)
    mtime = path.stat().st_mtime_ns
    build_teacher_cache(teacher, dataset, TAPS, path, {"k": 1}, progress=False)
    assert path.stat().st_mtime_ns == mtime  # reused, not rebuilt
    with pytest.warns(UserWarning, match="stale"):
        build_teacher_cache(teacher, dataset, TAPS, path, {"k": 2}, progress=False)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.warns(UserWarning, match="unreadable"):
        rebuilt = build_teacher_cache(teacher, dataset, TAPS, path, {"k": 2}, progress=False)
    assert torch.equal(rebuilt.fields["tap/agent"], first.fields["tap/agent"])
    assert not list(tmp_path.glob("*.tmp"))


def test_per_scene_taps_cannot_be_cached(dataset, tmp_path: Path) -> None:
    class SceneTap(TrackMLP):
        def forward(self, data):  # type: ignore[no-untyped-def]
            out = super().forward(data)
            self.tap_map(torch.zeros(1, 16))
            return out

    teacher = SceneTap("map", embed_dim=16, context=False)
    with pytest.raises(ValueError, match="per-agent"):
        build_teacher_cache(teacher, dataset, ["map"], tmp_path / "x.pt", {}, progress=False)


# --------------------------------------------------------------------- goal-based teacher
@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> SceneGraphDataset:
    """Six synthetic-town scenes (lanes around every focal agent)."""
    root = tmp_path_factory.mktemp("town")
    return SceneGraphDataset(open_source("synthetic:scenes=6"), root, progress=False)


def _densetnt_pair() -> tuple[DenseTNT, MaplessDenseTNT]:
    torch.manual_seed(0)
    return DenseTNT(hidden_dim=32, optimiser_steps=20), MaplessDenseTNT(hidden_dim=32)


def _goal_cache(teacher: DenseTNT, town: SceneGraphDataset, path: Path, **kwargs):  # type: ignore[no-untyped-def]
    kwargs.setdefault("dtype", torch.float32)
    return build_teacher_cache(teacher, town, TAPS, path, {"k": 1}, progress=False, **kwargs)


def test_a_goal_teacher_trains_from_the_cache_exactly_as_live(town, tmp_path: Path) -> None:
    teacher, student = _densetnt_pair()
    example = next(iter(DataLoader(town, batch_size=2)))
    distiller = Distiller.from_example(teacher, student, example)
    assert isinstance(distiller.output_kd, GoalHeatmapDistillation)
    # batches of the cache as of training: same float operations, bitwise equal taps
    cache = _goal_cache(teacher, town, tmp_path / "t.pt", batch_size=4)
    live_batch = next(iter(DataLoader(town, batch_size=4, shuffle=False)))
    cached_batch = next(iter(DataLoader(TeacherAnnotated(town, cache), batch_size=4)))
    distiller.train()
    live = distiller(live_batch, 0)
    cached = distiller(cached_batch, 0, teacher_outputs_from_batch(cached_batch, TAPS))
    assert set(live) == set(cached) and live["okd"].item() > 0.0
    for name, value in live.items():
        assert torch.equal(cached[name], value), name
    # the cached goals are each focal agent's 100 most probable, in top_goals' order
    with torch.no_grad():
        out = teacher.eval()(live_batch)
    keep = top_goals(out["goal_log_prob"], out["goal_agent"], 100)
    from_cache = teacher_outputs_from_batch(cached_batch, TAPS)["out"]
    assert from_cache["goal"].shape == (4 * 100, 2)
    for key in ("goal", "goal_log_prob", "goal_agent", "goal_batch"):
        assert torch.equal(from_cache[key], out[key][keep]), key
    for key in ("goal_frame", "target_mask"):
        assert torch.equal(from_cache[key], out[key]), key


def test_fewer_goals_than_top_n_are_all_kept_and_another_top_n_rebuilds(
    town, tmp_path: Path
) -> None:
    teacher, _ = _densetnt_pair()
    path = tmp_path / "t.pt"
    first = _goal_cache(teacher, town, path)
    assert first.goal_top_n == 100 and first.goals is not None
    assert torch.equal(first.goal_ptr, torch.arange(7) * 100)  # type: ignore[arg-type]
    with torch.no_grad():
        out = teacher.eval()(next(iter(DataLoader(town, batch_size=6))))
    counts = torch.bincount(out["goal_agent"])
    counts = counts[counts > 0]
    assert int(counts.min()) < 5000  # every agent has fewer goals than that
    with pytest.warns(UserWarning, match="holds 100 goals per agent, not 5000; rebuilding"):
        every = _goal_cache(teacher, town, path, goal_top_n=5000)
    assert every.goals is not None and every.goal_ptr is not None
    assert torch.equal(every.goal_ptr.diff(), counts)
    assert torch.equal(
        every.goals["scene"].long(), torch.repeat_interleave(torch.arange(6), counts)
    )


def test_corrupt_or_unsorted_goals_are_rebuilt(town, tmp_path: Path) -> None:
    from fokd_pyg.distill.teacher_cache import tensors_digest

    teacher, _ = _densetnt_pair()
    path = tmp_path / "t.pt"
    first = _goal_cache(teacher, town, path)
    raw = torch.load(path, weights_only=True)
    raw["goals"]["log_prob"][0] += 1.0
    torch.save(raw, path)
    with pytest.warns(UserWarning, match="fails its checksum"):
        again = _goal_cache(teacher, town, path)
    assert again.goals is not None and first.goals is not None
    assert torch.equal(again.goals["log_prob"], first.goals["log_prob"])
    raw = torch.load(path, weights_only=True)
    raw["goals"]["scene"] = raw["goals"]["scene"].flip(0)
    fields = {**raw["fields"], **{f"goal/{k}": v for k, v in raw["goals"].items()}}
    raw["sha256"] = tensors_digest(fields, raw["ptr"])  # a valid checksum, bad order
    torch.save(raw, path)
    with pytest.warns(UserWarning, match="goals not sorted by scene; rebuilding"):
        _goal_cache(teacher, town, path)


def _mapped_files() -> str:
    return Path("/proc/self/maps").read_text()


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc (Linux)")
def test_memory_mapped_and_in_memory_caches_give_equal_batches(town, tmp_path: Path) -> None:
    teacher, _ = _densetnt_pair()
    path = tmp_path / "t.pt"
    built = _goal_cache(teacher, town, path, dtype=torch.float16, mmap=False)
    assert not built.mapped
    memory = TeacherCache.load(path, {"k": 1}, mmap=False)
    mapped = TeacherCache.load(path, {"k": 1}, mmap=True)
    assert memory is not None and mapped is not None
    assert mapped.mapped and not memory.mapped
    assert str(path) in _mapped_files()  # the file is mapped, its tensors paged from it
    batches = [
        next(iter(DataLoader(TeacherAnnotated(town, c), batch_size=6))) for c in (memory, mapped)
    ]
    for store in ("agent", "teacher_goal"):
        a, b = batches[0][store], batches[1][store]
        assert set(a.keys()) == set(b.keys())
        for name in a.keys():
            if isinstance(a[name], torch.Tensor):
                assert torch.equal(a[name], b[name]), (store, name)
    assert batches[0]["teacher_goal"].pos.shape == (600, 2)


def test_the_cache_follows_the_graph_cache_mmap_setting(tmp_path: Path) -> None:
    teacher, _ = _densetnt_pair()
    source = open_source("synthetic:scenes=2")
    for setting in (True, False):
        graphs = SceneGraphDataset(source, tmp_path / "g", progress=False, mmap=setting)
        assert graph_cache_mmap(Subset(graphs, [0, 1])) is setting
        cache = build_teacher_cache(
            teacher, graphs, TAPS, tmp_path / f"{setting}.pt", {}, progress=False
        )
        assert cache.mapped is setting
    # auto: by size against the threshold
    graphs = SceneGraphDataset(source, tmp_path / "g", progress=False)
    assert graph_cache_mmap(graphs) is None
    path = tmp_path / "auto.pt"
    assert not build_teacher_cache(teacher, graphs, TAPS, path, {}, progress=False).mapped
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("FOKD_MMAP_BYTES", "1000")
        assert build_teacher_cache(teacher, graphs, TAPS, path, {}, progress=False).mapped


def test_the_cache_is_built_without_the_goal_search(
    town, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Goal KD reads only the heat map: building runs the teacher with ``goal_search``
    off (the search is never called) and switches it back on afterwards."""
    import fokd_pyg.nn.densetnt.model as model

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the goal-set search ran while caching")

    teacher, _ = _densetnt_pair()
    monkeypatch.setattr(model, "optimise_goal_sets", refuse)
    cache = _goal_cache(teacher, town, tmp_path / "t.pt")
    assert teacher.goal_search is True and cache.goals is not None
    with pytest.raises(AssertionError, match="search ran"), torch.no_grad():
        teacher.eval()(next(iter(DataLoader(town, batch_size=2))))


def test_a_goal_teacher_without_goal_outputs_is_refused_naming_them(
    dataset, tmp_path: Path
) -> None:
    class NoGoals(TrackMLP):
        output_distribution = "goal_heatmap"

    teacher = NoGoals("map", embed_dim=16)
    with pytest.raises(KeyError, match=r"output lacks \['goal', 'goal_log_prob'"):
        build_teacher_cache(teacher, dataset, TAPS, tmp_path / "x.pt", {}, progress=False)
    assert not (tmp_path / "x.pt").exists()
