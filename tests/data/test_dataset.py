"""Tests for fokd_pyg/data/dataset.py: the cached, parallel-built graph dataset."""

from __future__ import annotations

import functools
import json
import pickle
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

import fokd_pyg.data.graph_cache_files as cache_files_module
from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.scene_files import SceneFiles, save_scene
from fokd_pyg.graph import SceneGraph, build_graph
from fokd_pyg.scene import Scene, SceneError

#: The fixtures' types: ``assert_same_graph``, ``random_source`` and ``scene_files``.
SameGraph = Callable[[SceneGraph, SceneGraph], None]
MakeSource = Callable[..., "RandomSource"]
MakeFiles = Callable[[Path, int], SceneFiles]


class RandomSource:
    """In-test :class:`SceneSource`: deterministic random scenes; counts reads, can fail
    at one index and can be slow."""

    def __init__(
        self,
        make: Callable[[int], Scene],
        size: int,
        seed: int = 0,
        fail_at: int | None = None,
        delay: float = 0.0,
    ) -> None:
        self.make = make
        self.size, self.seed, self.fail_at, self.delay = size, seed, fail_at, delay
        self.name = "random test/source"
        self.reads = 0

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int) -> Scene:
        self.reads += 1
        time.sleep(self.delay)
        if index == self.fail_at:
            raise OSError("disk on fire")
        return self.make(self.seed * 100_000 + index)

    def cache_key(self) -> dict[str, Any]:
        return {"source": "random", "size": self.size, "seed": self.seed}


def open_ds(source: Any, root: Path, **kwargs: Any) -> SceneGraphDataset:
    kwargs.setdefault("progress", False)
    return SceneGraphDataset(source, root, **kwargs)


def _scene_files(folder: Path, count: int, make: Callable[[int], Scene]) -> SceneFiles:
    """A :class:`SceneFiles` source (picklable, so spawned workers can use it)."""
    for i in range(count):
        save_scene(folder / f"scene-{i:03d}.npz", make(i))
    return SceneFiles(folder)


@pytest.fixture
def random_source(random_scene: Callable[..., Scene]) -> MakeSource:
    """``random_source(size, seed=0, fail_at=None, delay=0.0)``: a :class:`RandomSource`
    of ``random_scene`` scenes."""
    return functools.partial(RandomSource, random_scene)


@pytest.fixture
def scene_files(random_scene: Callable[..., Scene]) -> MakeFiles:
    """``scene_files(folder, count)``: ``random_scene(0 .. count - 1)`` saved in ``folder``
    as a :class:`SceneFiles` source (picklable, so spawned workers can use it)."""
    return functools.partial(_scene_files, make=random_scene)


def cache_dirs(root: Path) -> list[Path]:
    return [p for p in root.iterdir() if p.is_dir()] if root.exists() else []


@pytest.mark.parametrize("workers", [0, 2])
def test_graphs_equal_build_graph(
    tmp_path: Path,
    workers: int,
    scene_files: MakeFiles,
    assert_same_graph: SameGraph,
) -> None:
    source = scene_files(tmp_path / "scenes", 13)
    ds = open_ds(
        source, tmp_path / "c", workers=workers, shard_size=4, graph_kwargs={"radius": 8.0}
    )
    assert len(ds) == 13
    assert len(list(ds.cache_dir.glob("shard-*.pt"))) == 4
    for i in range(13):
        assert_same_graph(ds[i], build_graph(source[i], radius=8.0))
    assert_same_graph(ds[-1], build_graph(source[12], radius=8.0))
    report = ds.build_report
    assert report is not None
    assert (report["scenes"], report["shards"], report["workers"]) == (13, 4, workers)
    assert report["builder_cpu_s"] > 0 and report["wall_s"] > 0
    reopened = open_ds(source, tmp_path / "c", graph_kwargs={"radius": 8.0})
    assert reopened.build_report is None  # nothing built


def test_parallel_build_writes_identical_shards(tmp_path: Path, scene_files: MakeFiles) -> None:
    source = scene_files(tmp_path / "scenes", 10)
    one = open_ds(source, tmp_path / "a", workers=0, shard_size=4)
    two = open_ds(source, tmp_path / "b", workers=2, shard_size=4)
    assert one.cache_dir.name == two.cache_dir.name
    for a in sorted(one.cache_dir.glob("shard-*.pt")):
        assert a.read_bytes() == (two.cache_dir / a.name).read_bytes()


def test_concurrent_opens_build_once(tmp_path: Path, random_source: MakeSource) -> None:
    source = random_source(12, delay=0.02)  # slow enough for the opens to overlap
    threads = [
        threading.Thread(target=open_ds, args=(source, tmp_path), kwargs={"shard_size": 4})
        for _ in range(2)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert source.reads == 12  # the second open waited for the first and read its cache


def test_memory_mapped_open_reads_the_same_graphs(
    tmp_path: Path,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    source = random_source(9)
    open_ds(source, tmp_path, shard_size=4)
    mapped = open_ds(source, tmp_path, shard_size=4, mmap=True)
    for i in range(9):
        assert_same_graph(mapped[i], build_graph(source[i]))
    shard = mapped.cache_dir / "shard-00002.pt"
    del mapped  # truncating a mapped file in place would fault its readers (SIGBUS)
    corrupt_truncate(shard)
    with pytest.warns(UserWarning, match=r"corrupt cache shard .*shard-00002\.pt"):
        repaired = open_ds(source, tmp_path, mmap=True, shard_size=4)
    assert_same_graph(repaired[8], build_graph(source[8]))


def test_a_mapped_cache_reads_with_pread_and_keeps_no_mapping(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    """The pages an epoch touches must not stay in the process: no shard stays mapped."""
    from fokd_pyg.data import shard_file
    from fokd_pyg.data.shard_file import FileTensor

    monkeypatch.setattr(shard_file, "MAX_OPEN_FILES", 2)  # 3 shards: files get closed

    source = random_source(9)
    open_ds(source, tmp_path, shard_size=4)
    mapped = open_ds(source, tmp_path, shard_size=4, mmap=True)
    fields = mapped._shards[0].fields
    assert any(isinstance(e.get("data"), FileTensor) for e in fields)
    for i in [8, 0, 5, 3, 1, 7, 2, 6, 4]:
        assert_same_graph(mapped[i], build_graph(source[i]))
    maps = Path("/proc/self/maps")
    if maps.exists():
        assert str(mapped.cache_dir) not in maps.read_text()
    assert len(shard_file._OPEN) <= 2
    mapped[0]  # reopens shard 0, closing the least recently read
    copy = pickle.loads(pickle.dumps(mapped))  # a spawned loader worker reopens the files
    assert_same_graph(copy[6], build_graph(source[6]))
    again = pickle.loads(pickle.dumps(mapped))
    shard = mapped.cache_dir / "shard-00001.pt"
    shard.write_bytes(shard.read_bytes())  # same bytes, but another file now
    with pytest.raises(OSError, match=r"shard-00001\.pt was replaced since it was opened"):
        again[4]


def test_a_cache_larger_than_the_threshold_is_mapped_by_default(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    source = random_source(6)
    built = open_ds(source, tmp_path, shard_size=4)  # fresh build, default threshold
    assert not built.mapped
    monkeypatch.setenv("FOKD_MMAP_BYTES", "1")  # every cache is "large"
    mapped = open_ds(source, tmp_path, shard_size=4)
    assert mapped.mapped and not open_ds(source, tmp_path, shard_size=4, mmap=False).mapped
    assert_same_graph(mapped[5], build_graph(source[5]))
    monkeypatch.setenv("FOKD_MMAP_BYTES", str(10**12))
    assert not open_ds(source, tmp_path, shard_size=4).mapped
    assert open_ds(source, tmp_path, shard_size=4, mmap=True).mapped


def test_cache_hit_reads_no_scene(
    tmp_path: Path,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    open_ds(random_source(10), tmp_path, shard_size=4)
    source = random_source(10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = open_ds(source, tmp_path, shard_size=4)
    assert source.reads == 0
    assert_same_graph(ds[7], build_graph(source[7]))


def test_cache_key_covers_source_params_and_schema(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, random_source: MakeSource
) -> None:
    base = open_ds(random_source(3), tmp_path).cache_dir
    assert base.parent == tmp_path and base.name.startswith("random_test_source-")
    # defaults are part of the key, so spelling one out changes nothing
    assert open_ds(random_source(3), tmp_path, graph_kwargs={"radius": 50.0}).cache_dir == base
    others = {
        open_ds(random_source(3), tmp_path, graph_kwargs={"radius": 20.0}).cache_dir,
        open_ds(random_source(3, seed=1), tmp_path).cache_dir,
    }
    monkeypatch.setattr(cache_files_module, "SCHEMA_VERSION", 999)
    others.add(open_ds(random_source(3), tmp_path).cache_dir)
    assert len(others) == 3 and base not in others


def test_bad_graph_kwargs_raise(tmp_path: Path, random_source: MakeSource) -> None:
    with pytest.raises(ValueError, match="graph_kwargs.*radius_m"):
        open_ds(random_source(2), tmp_path, graph_kwargs={"radius_m": 3.0})
    with pytest.raises(ValueError, match="workers"):
        open_ds(random_source(2), tmp_path, workers=-1)


def corrupt_truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:100])


def corrupt_flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: only the checksum can tell
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [corrupt_truncate, corrupt_flip, Path.unlink])
def test_corrupt_shard_is_rebuilt_with_warning(
    tmp_path: Path,
    damage: Any,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    first = open_ds(random_source(9), tmp_path, shard_size=4)
    shard = first.cache_dir / "shard-00001.pt"
    good = shard.read_bytes()
    damage(shard)
    source = random_source(9)
    with pytest.warns(UserWarning, match=r"corrupt cache shard .*shard-00001\.pt"):
        ds = open_ds(source, tmp_path, shard_size=4)
    assert source.reads == 4  # only the damaged shard's scenes
    assert shard.read_bytes() == good
    for i in range(9):
        assert_same_graph(ds[i], build_graph(source[i]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        open_ds(random_source(9), tmp_path, shard_size=4)  # repaired manifest: clean open


def test_corrupt_or_stale_manifest_rebuilds_all(tmp_path: Path, random_source: MakeSource) -> None:
    cache = open_ds(random_source(6), tmp_path, shard_size=4).cache_dir
    manifest = cache / "manifest.json"
    manifest.write_text("{not json")
    with pytest.warns(UserWarning, match=r"unreadable cache manifest .*manifest\.json"):
        open_ds(source := random_source(6), tmp_path, shard_size=4)
    assert source.reads == 6
    content = json.loads(manifest.read_text())
    content["key"]["graph"]["radius"] = 1.0
    manifest.write_text(json.dumps(content))
    with pytest.warns(UserWarning, match=r"stale cache manifest .*manifest\.json"):
        ds = open_ds(source := random_source(6), tmp_path, shard_size=4)
    assert source.reads == 6 and json.loads(manifest.read_text())["key"] == ds.key


@pytest.mark.parametrize("workers", [0, 2])
def test_unreadable_scene_names_file_and_leaves_nothing(
    tmp_path: Path, workers: int, scene_files: MakeFiles
) -> None:
    source = scene_files(tmp_path / "scenes", 12)
    bad = tmp_path / "scenes" / "scene-009.npz"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(SceneError, match=r"scene-009\.npz") as info:
        open_ds(source, tmp_path / "cache", workers=workers, shard_size=4)
    assert info.value.source == str(bad) and info.value.scene_id == "scene-009"
    assert cache_dirs(tmp_path / "cache") == []


def test_failure_while_repairing_removes_the_partial_work(
    tmp_path: Path, random_source: MakeSource
) -> None:
    cache = open_ds(random_source(8), tmp_path, shard_size=4).cache_dir
    corrupt_flip(cache / "shard-00000.pt")
    with pytest.warns(UserWarning), pytest.raises(RuntimeError, match=r"index 2.*disk on fire"):
        open_ds(random_source(8, fail_at=2), tmp_path, shard_size=4)
    assert sorted(p.name for p in cache.iterdir()) == ["manifest.json", "shard-00001.pt"]
    with pytest.warns(UserWarning, match="shard-00000"):
        assert len(open_ds(random_source(8), tmp_path, shard_size=4)) == 8


def test_other_errors_name_the_scene_index(
    tmp_path: Path,
    random_source: MakeSource,
    scene_files: MakeFiles,
) -> None:
    with pytest.raises(RuntimeError, match=r"random test/source: scene index 5: .*disk on fire"):
        open_ds(random_source(8, fail_at=5), tmp_path / "r", shard_size=2)
    source = scene_files(tmp_path / "scenes", 6)
    with pytest.raises(
        RuntimeError, match=r"index (\d+): scene 'rand-\1' .*scene-00\1.npz.*radius"
    ):
        open_ds(source, tmp_path / "c", workers=2, shard_size=2, graph_kwargs={"radius": -1})
    assert cache_dirs(tmp_path / "r") == [] and cache_dirs(tmp_path / "c") == []


def test_dataset_pickles_for_spawned_loader_workers(
    tmp_path: Path,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    ds = open_ds(random_source(5), tmp_path, shard_size=2)
    copy = pickle.loads(pickle.dumps(ds))
    assert len(copy) == 5
    assert_same_graph(copy[4], ds[4])


def test_items_are_fresh_copies(tmp_path: Path, random_source: MakeSource) -> None:
    ds = open_ds(random_source(4), tmp_path)
    want = ds[1]["agent"].y.clone()
    ds[1]["agent"].y.mul_(0).add_(7)
    assert torch.equal(ds[1]["agent"].y, want)


def test_pyg_loader_transform_and_subsets(tmp_path: Path, random_source: MakeSource) -> None:
    source = random_source(7)

    def tag(graph: SceneGraph) -> SceneGraph:
        graph.tagged = torch.ones(1)
        return graph

    ds = open_ds(source, tmp_path, transform=tag, shard_size=3)
    batch = next(iter(DataLoader(ds[2:6], batch_size=4)))
    assert batch.num_graphs == 4 and batch.tagged.shape == (4,)
    assert batch.scene_id == [f"rand-{i}" for i in range(2, 6)]
    counts = [build_graph(source[i])["agent"].num_nodes for i in range(2, 6)]
    offsets = torch.tensor([0, *np.cumsum(counts)[:-1]])
    assert torch.equal(batch["agent"].focal_index, offsets)  # focal is agent 0 of each
    assert torch.equal(batch["agent"].is_focal.nonzero().flatten(), offsets)


class FirstScenes:
    """The first ``size`` scenes of a source."""

    def __init__(self, source: Any, size: int) -> None:
        self.source, self.size, self.name = source, size, f"{source.name}-first{size}"

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int) -> Scene:
        return self.source[index]

    def cache_key(self) -> dict[str, Any]:
        return {"first": self.size, "of": self.source.cache_key()}


def test_argoverse1_mini_scenes_round_trip(
    shared_data: Path, tmp_path: Path, assert_same_graph: SameGraph
) -> None:
    from fokd_pyg.data.argoverse1 import Argoverse1Mini

    source = FirstScenes(Argoverse1Mini(str(shared_data / "argoverse1_mini" / "val.npz")), 12)
    ds = open_ds(source, tmp_path, shard_size=5)
    for i in (0, 4, 5, 11):
        assert_same_graph(ds[i], build_graph(source[i]))
    assert ds[11].scene_id == source[11].scene_id


def test_a_complete_cache_reads_on_a_read_only_file_system(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    random_source: MakeSource,
    assert_same_graph: SameGraph,
) -> None:
    import errno

    from fokd_pyg.files import OutputError

    source = random_source(5)
    open_ds(source, tmp_path, shard_size=4)

    def read_only(*args: Any, **kwargs: Any) -> Any:
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(cache_files_module, "exclusive_lock", read_only)
    ds = open_ds(source, tmp_path, shard_size=4)  # complete: read without the lock
    assert_same_graph(ds[4], build_graph(source[4]))
    with pytest.raises(OutputError, match="cannot lock the graph cache .*Read-only"):
        open_ds(random_source(7), tmp_path / "other", shard_size=4)  # would need building


_SCRIPT = """\
import sys
from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source

{guard}ds = SceneGraphDataset(open_source("synthetic:scenes=8"), sys.argv[1], workers=2,
{indent}                       progress=False, shard_size=4)
{indent}print("built", len(ds))
"""

#: Unguarded, but it only reads a built cache: a spawned child's re-run opens it too.
_READ_SCRIPT = """\
import multiprocessing, sys
from fokd_pyg.data.dataset import SceneGraphDataset
from fokd_pyg.data.registry import open_source

ds = SceneGraphDataset(open_source("synthetic:scenes=8"), sys.argv[1], progress=False)

def size(_):
    return len(ds)

if __name__ == "__main__":
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        print("sizes", pool.map(size, [0]))
"""


@pytest.mark.parametrize("case", ["unguarded", "guarded", "unguarded, cache built"])
def test_a_main_script_building_with_workers(tmp_path: Path, case: str) -> None:
    """Workers re-run the main script: unguarded, its dataset used to wait forever for the
    cache lock held by the parent; now the build fails at once saying what to do. A
    re-run that finds the cache unlocked opens it as before."""
    import subprocess
    import sys

    from fokd_pyg.data.registry import open_source

    guard, indent = ('if __name__ == "__main__":\n    ', "    ") if case == "guarded" else ("", "")
    script = tmp_path / "build.py"
    script.write_text(_SCRIPT.format(guard=guard, indent=indent))
    if case == "unguarded, cache built":
        open_ds(open_source("synthetic:scenes=8"), tmp_path / "cache", shard_size=4)
        script.write_text(_READ_SCRIPT)
    result = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "cache")],
        capture_output=True,
        text=True,
        timeout=240,  # before the fix the unguarded script never ended
    )
    if case == "guarded":
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == "built 8"
    elif case == "unguarded":
        assert result.returncode == 1
        last = result.stderr.strip().splitlines()[-1]
        assert last.startswith("RuntimeError: a worker building synthetic died")
        assert 'if __name__ == "__main__":' in last
        assert f"re-ran the main script {script}, and its cache is locked by pid" in result.stderr
        assert cache_dirs(tmp_path / "cache") == []
    else:
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == "sizes [8]"
