"""The shipped weights (``weights/``): each file matches its manifest entry, loads without
running code, and reproduces the model card's validation metrics exactly."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
MANIFEST = WEIGHTS / "manifest.json"
ENTRIES = json.loads(MANIFEST.read_text()) if MANIFEST.is_file() else {}


def test_every_shipped_file_is_in_the_manifest_and_small() -> None:
    files = sorted(p.name for p in WEIGHTS.glob("*.safetensors"))
    assert files == sorted(Path(e["file"]).name for e in ENTRIES.values())
    for entry in ENTRIES.values():
        path = WEIGHTS.parent / entry["file"]
        data = path.read_bytes()
        assert len(data) == entry["bytes"] <= 4 * 1024 * 1024
        assert hashlib.sha256(data).hexdigest() == entry["sha256"]
        assert entry["sha256"] in (WEIGHTS / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(ENTRIES))
def test_a_shipped_file_reproduces_its_card(name: str, shared_data: Path, tmp_path: Path) -> None:
    from torch_geometric.loader import DataLoader

    from fokd_pyg.evaluate import evaluate
    from fokd_pyg.training import load_dataset, load_trained

    entry = ENTRIES[name]
    model, config = load_trained(WEIGHTS.parent / entry["file"])
    assert config.backbone == entry["config"]["backbone"]
    assert config.input == entry["config"]["input"]
    config.cache_dir = str(tmp_path / "cache")
    loader = DataLoader(load_dataset(entry["val_data"], config, progress=False), batch_size=32)
    # equal to the card's printed digits and far beyond (float sums may change in their last
    # bits with the number of threads)
    assert evaluate(model, loader) == pytest.approx(entry["metrics"], rel=0, abs=1e-6)


@pytest.mark.parametrize("name", sorted(n for n in ENTRIES if n.endswith("_teacher")))
def test_a_shipped_teacher_distils_a_student(name: str, shared_data: Path, tmp_path: Path) -> None:
    import torch

    from fokd_pyg.cli import main
    from fokd_pyg.files import file_digest

    teacher = WEIGHTS.parent / ENTRIES[name]["file"]
    out = tmp_path / "student"
    argv = ["distill", "--teacher", str(teacher), "--data", "av1-mini:val", "--limit", "8",
            "--epochs", "1", "--batch-size", "4", "--cache-teacher", "--quiet",
            "--cache-dir", str(tmp_path / "cache"), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    saved = torch.load(out / "last.pt")["config"]
    assert saved["backbone"] == ENTRIES[name]["config"]["backbone"] and saved["input"] == "mapless"
    assert saved["distill"]["teacher_sha1"] == file_digest(teacher)
