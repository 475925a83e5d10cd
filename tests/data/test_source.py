"""Tests for fokd_pyg/data/source.py: where named datasets live (``$FOKD_DATA``), the
source protocol, the first-N-scenes source and the scene-range source."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from fokd_pyg.data.registry import open_source
from fokd_pyg.data.source import FirstScenes, SceneRange, SceneSource, data_root, validates_scenes


def test_data_root_is_fokd_data_when_it_is_a_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("FOKD_DATA", str(tmp_path))
    assert data_root() == tmp_path
    monkeypatch.setenv("FOKD_DATA", str(tmp_path / "missing"))
    assert data_root() is None
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("FOKD_DATA", str(tmp_path / "file"))
    assert data_root() is None
    monkeypatch.setenv("FOKD_DATA", "")
    assert data_root() is None
    monkeypatch.delenv("FOKD_DATA")
    assert data_root() is None  # no search of its own, whatever the working directory


class _Listed:
    """A source over a list of items, counting reads."""

    def __init__(self, items: list[Any]) -> None:
        self.items, self.name, self.reads = items, "listed", 0

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> Any:
        self.reads += 1
        return self.items[index]

    def cache_key(self) -> dict[str, Any]:
        return {"source": "listed", "size": len(self.items)}


def test_sources_satisfy_the_protocol() -> None:
    assert isinstance(open_source("synthetic:scenes=2"), SceneSource)
    assert isinstance(_Listed([]), SceneSource)
    assert isinstance(FirstScenes(_Listed([1]), 1), SceneSource)
    assert not isinstance([1, 2], SceneSource)  # no name, no cache_key


def test_first_scenes_are_the_first_of_their_source() -> None:
    inner = _Listed(list("abcdef"))
    first = FirstScenes(inner, 4)
    assert len(first) == 4 and first.name == "listed-first4"
    assert [first[i] for i in range(4)] == list("abcd") and first[-1] == "d"
    assert inner.reads == 5  # reads only what is asked for
    assert first.cache_key() == {"source": "listed", "size": 6, "first": 4}
    assert repr(first).startswith("FirstScenes(") and repr(first).endswith(", 4)")
    with pytest.raises(IndexError, match="scene 4 out of range for 4 scenes"):
        first[4]
    with pytest.raises(IndexError, match="scene -5 out of range"):
        first[-5]


def test_first_scenes_of_a_smaller_source_are_all_of_them() -> None:
    first = FirstScenes(_Listed(list("ab")), 10)
    assert len(first) == 2 and first.name == "listed-first2"
    assert first.cache_key()["first"] == 2  # the same scenes, the same key as a limit of 2
    assert FirstScenes(_Listed(list("ab")), 2).cache_key() == first.cache_key()
    with pytest.raises(ValueError, match="count must be >= 1, got 0"):
        FirstScenes(_Listed(list("ab")), 0)


def test_scene_range_is_a_python_slice_of_its_source() -> None:
    inner = _Listed(list("abcdef"))
    tail = SceneRange(inner, 4, None)
    assert len(tail) == 2 and [tail[0], tail[1], tail[-1]] == ["e", "f", "f"]
    assert tail.name == "listed-4to6" and isinstance(tail, SceneSource)
    assert tail.cache_key() == {"source": "listed", "size": 6, "range": [4, 6]}
    head = SceneRange(inner, None, -2)  # negative bounds count from the end
    assert [head[i] for i in range(len(head))] == list("abcd")
    assert SceneRange(inner, 2, 100).cache_key()["range"] == [2, 6]  # clipped
    assert SceneRange(inner, 0, 3).cache_key() != SceneRange(inner, 3, 6).cache_key()
    with pytest.raises(IndexError, match="scene 2 out of range for 2 scenes"):
        tail[2]
    with pytest.raises(ValueError, match=r"scenes \[5:2\] of listed \(6 scenes\) are empty"):
        SceneRange(inner, 5, 2)
    with pytest.raises(ValueError, match=r"scenes \[6:\] of listed"):
        SceneRange(inner, 6, None)


def test_wrapped_sources_say_whether_their_source_validates_scenes() -> None:
    town = open_source("synthetic:scenes=3")
    assert validates_scenes(town) and not validates_scenes(_Listed([1]))
    for wrapped in (FirstScenes(town, 2), SceneRange(town, 1, None)):
        assert validates_scenes(wrapped)
    assert not validates_scenes(FirstScenes(_Listed([1, 2]), 1))
    assert not validates_scenes(SceneRange(_Listed([1, 2]), 0, 1))
