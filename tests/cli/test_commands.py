"""Tests for fokd_pyg/cli/commands.py: every command on small data, end to end."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from fokd_pyg.cli import main
from fokd_pyg.nn.registry import build_backbone
from fokd_pyg.training import trained_config
from fokd_pyg.training.checkpoint import load_checkpoint

FAST = ["--quiet", "--preprocess-workers", "0", "--batch-size", "4", "--epochs", "1"]


def fails(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    """Run ``fokd argv``, expect exit status 2 and one error line; that line."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("fokd: error: ") and err.count("\n") == 1, err
    return err


def test_data_synth_stats_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "town"
    assert (
        main(["data", "synth", "--out", str(out), "--scenes", "6", "--seed", "3", "--quiet"]) == 0
    )
    assert len(list(out.glob("*.npz"))) == 6
    assert main(["data", "stats", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "6 scenes" in printed and "cv_minFDE_1" in printed and "oracle_minFDE_1" in printed
    png = tmp_path / "scene.png"
    assert main(["plot", "scene", f"scenes:{out}", "--index", "2", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "out of range" in fails(
        ["plot", "scene", str(out), "--index", "6", "--out", str(png)], capsys
    )


def test_unknown_source_is_a_clear_error(capsys: pytest.CaptureFixture) -> None:
    assert "unknown data source 'nowhere:x'" in fails(["data", "stats", "nowhere:x"], capsys)
    with pytest.raises(ValueError, match="unknown data source 'nowhere:x'"):
        main(["--debug", "data", "stats", "nowhere:x"])


def test_train_distill_eval_and_plot_predictions(
    tmp_path: Path, scene_folder: Callable[..., str], capsys: pytest.CaptureFixture
) -> None:
    data = scene_folder(tmp_path / "scenes", 8, agents=4)
    cache = ["--cache-dir", str(tmp_path / "cache")]
    common = ["--backbone", "track-mlp", "--data", data, *FAST, *cache]
    teacher = tmp_path / "teacher"
    assert main(["train", *common, "--input", "map", "--out", str(teacher)]) == 0
    assert main(["train", *common, "--input", "mapless", "--out", str(tmp_path / "base")]) == 0
    warm = ["--init-from", str(tmp_path / "base" / "last.pt"), "--out", str(tmp_path / "warm")]
    assert main(["train", *common, "--input", "mapless", *warm]) == 0
    assert trained_config(tmp_path / "warm" / "last.pt").init_from == str(
        tmp_path / "base" / "last.pt"
    )
    student = tmp_path / "fokd"
    args = ["distill", *common, "--teacher", str(teacher / "last.pt"), "--out", str(student)]
    flags = ["--cache-teacher", "--no-variational", "--no-mode-kd", "--tau", "0.7"]
    flags += ["--mode-matching", "trajectory", "--init-from-teacher"]
    assert main([*args, *flags, "--lambda-fd", "2,0.5@1"]) == 0
    ckpt = load_checkpoint(student / "last.pt")
    assert ckpt["config"]["input"] == "mapless"
    saved = ckpt["config"]["distill"]
    assert (saved["variational"], saved["mode_kd"], saved["tau"]) == (False, False, 0.7)
    assert saved["mode_matching"] == "trajectory" and saved["init_from_teacher"] is True
    # the exported student is exactly a mapless network: same keys and shapes
    plain = build_backbone("track-mlp", "mapless", embed_dim=32).state_dict()
    assert {k: v.shape for k, v in ckpt["model"].items()} == {k: v.shape for k, v in plain.items()}
    assert any(k.startswith("distiller.feature_kd") for k in ckpt["objective"])
    capsys.readouterr()
    ckpts = [teacher / "last.pt", tmp_path / "base" / "last.pt", student / "last.pt"]
    eval_args = ["eval", "--data", data, "--quiet", *cache]
    assert main([*eval_args, *(x for c in ckpts for x in ("--ckpt", str(c)))]) == 0
    table = capsys.readouterr().out
    assert "minFDE_6" in table and "fokd/last.pt" in table and "teacher/last.pt" in table
    png = tmp_path / "pred.png"
    plot = ["plot", "predictions", data, "--index", "1", "--out", str(png)]
    assert main([*plot, *(x for c in ckpts for x in ("--ckpt", str(c)))]) == 0
    assert png.stat().st_size > 10_000


def test_distill_refuses_a_mapless_teacher_unless_asked_for_the_control(
    tmp_path: Path, scene_folder: Callable[..., str], capsys: pytest.CaptureFixture
) -> None:
    data = scene_folder(tmp_path / "scenes", 4, agents=3)
    common = ["--backbone", "track-mlp", "--data", data, *FAST]
    common += ["--cache-dir", str(tmp_path / "cache")]
    assert main(["train", *common, "--input", "mapless", "--out", str(tmp_path / "m")]) == 0
    teacher = str(tmp_path / "m" / "last.pt")
    err = fails(["distill", *common, "--teacher", teacher, "--out", str(tmp_path / "s")], capsys)
    assert "must be map-based" in err
    # the self-distillation control asks for a mapless teacher, and only a mapless one
    control = ["distill", *common, "--teacher", teacher, "--mapless-teacher"]
    assert main([*control, "--out", str(tmp_path / "s"), "--mode-matching", "winner"]) == 0
    saved = load_checkpoint(tmp_path / "s" / "last.pt")["config"]
    assert saved["input"] == "mapless" and saved["distill"]["mapless_teacher"] is True
    assert saved["distill"]["mode_matching"] == "winner"
    assert main(["train", *common, "--input", "map", "--out", str(tmp_path / "t")]) == 0
    wrong = [*control[:-2], str(tmp_path / "t" / "last.pt"), *control[-1:], "--out", "x"]
    assert "is a map model; mapless_teacher=True" in fails(wrong, capsys)


def test_teacher_refuses_a_mapless_batch() -> None:
    from torch_geometric.loader import DataLoader

    from fokd_pyg.data.synthetic import SyntheticTown
    from fokd_pyg.graph import build_graph, mapless

    graph = mapless(build_graph(SyntheticTown(scenes=2)[0]))
    model = build_backbone("track-mlp", "map")
    with pytest.raises(ValueError, match="'lane'"), torch.no_grad():
        model(next(iter(DataLoader([graph], batch_size=1))))


def test_densetnt_distils_from_the_cache_evaluates_both_objectives_and_plots_its_heat_map(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    import fokd_pyg.viz as viz

    data = "synthetic:scenes=4"
    small = ["--model-kwargs", '{"hidden_dim": 32, "optimiser_steps": 20, "restarts": 4}']
    common = ["--backbone", "densetnt", "--data", data, *FAST, *small]
    common += ["--cache-dir", str(tmp_path / "cache")]
    teacher = tmp_path / "teacher" / "last.pt"
    assert main(["train", *common, "--input", "map", "--out", str(teacher.parent)]) == 0
    args = ["distill", *common, "--teacher", str(teacher), "--cache-teacher"]
    assert main([*args, "--out", str(tmp_path / "fokd")]) == 0
    (cache,) = (tmp_path / "cache" / "teacher").glob("*.pt")
    stored = torch.load(cache, weights_only=True)
    assert stored["goal_top_n"] == 100 and stored["goals"]["scene"].tolist() == sorted(
        stored["goals"]["scene"].tolist()
    )
    log = [json.loads(x) for x in (tmp_path / "fokd" / "log.jsonl").read_text().splitlines()]
    assert any(row.get("train/okd", 0) > 0 for row in log), log
    # every focal agent of the town has lanes near it: goals for all, and the log says so
    assert [row["train/okd/agents_without_goals"] for row in log if "train/okd" in row] == [0.0]
    capsys.readouterr()
    rows = {}
    for objective in ("miss_rate", "min_fde"):
        ev = ["eval", "--data", data, "--ckpt", str(teacher), "--json", "--quiet"]
        assert (
            main([*ev, "--cache-dir", str(tmp_path / "cache"), "--goal-objective", objective]) == 0
        )
        rows.update(json.loads(capsys.readouterr().out))
    assert set(rows) == {"teacher/last.pt (miss_rate goals)", "teacher/last.pt (min_fde goals)"}
    assert rows["teacher/last.pt (miss_rate goals)"] != rows["teacher/last.pt (min_fde goals)"]
    bad = ["eval", "--data", data, "--ckpt", str(teacher), "--goal-objective", "brier"]
    assert "--goal-objective must be one of miss_rate, min_fde, got 'brier'" in fails(bad, capsys)
    student = tmp_path / "fokd" / "last.pt"
    wrong = ["eval", "--data", data, "--ckpt", str(student), "--goal-objective", "min_fde"]
    assert "no --ckpt is one" in fails(wrong, capsys)
    png = tmp_path / "pred.png"
    drawn: list[tuple[int, object]] = []
    draw_heatmap = viz._draw_heatmap

    def recording(ax, origin, rot, goals, prob):  # type: ignore[no-untyped-def]
        layer = draw_heatmap(ax, origin, rot, goals, prob)
        drawn.append((len(goals), layer))
        return layer

    monkeypatch.setattr(viz, "_draw_heatmap", recording)
    plot = ["plot", "predictions", data, "--ckpt", str(teacher), "--ckpt", str(student)]
    assert main([*plot, "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # one heat map, the teacher's (the student has none), drawn as a layer of its goals
    assert len(drawn) == 1 and drawn[0][0] > 0
    assert drawn[0][1] is not None and drawn[0][1].get_label() == viz.HEATMAP_LABEL
    # the distilled student exports as a plain mapless network that reloads as itself
    from torch_geometric.loader import DataLoader

    from fokd_pyg.data.registry import open_source
    from fokd_pyg.graph import build_graph, mapless
    from fokd_pyg.nn.densetnt import MaplessDenseTNT
    from fokd_pyg.training.checkpoint import load_trained

    exported = tmp_path / "student.safetensors"
    assert main(["export", str(student), "--out", str(exported)]) == 0
    (model, _), (again, config) = load_trained(student), load_trained(exported)
    assert isinstance(again, MaplessDenseTNT) and config.input == "mapless"
    assert sum(p.numel() for p in again.parameters()) < 382_073  # hidden_dim 32 here
    graph = mapless(build_graph(open_source(data)[0]))
    batch = next(iter(DataLoader([graph], batch_size=1)))
    with torch.no_grad():
        a, b = model.eval()(batch), again.eval()(batch)
    assert all(torch.equal(a[k], b[k]) for k in ("loc", "scale", "pi"))


def test_lanegcn_trains_distils_from_the_cache_evaluates_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import json

    data = "synthetic:scenes=4"
    common = ["--backbone", "lanegcn", "--data", data, *FAST]
    common += ["--cache-dir", str(tmp_path / "cache")]
    teacher = tmp_path / "teacher" / "last.pt"
    assert main(["train", *common, "--input", "map", "--out", str(teacher.parent)]) == 0
    args = ["distill", *common, "--teacher", str(teacher), "--cache-teacher"]
    assert main([*args, "--out", str(tmp_path / "fokd")]) == 0
    assert list((tmp_path / "cache" / "teacher").glob("*.pt"))
    log = [json.loads(x) for x in (tmp_path / "fokd" / "log.jsonl").read_text().splitlines()]
    assert any(row.get("train/okd", 0) > 0 for row in log), log
    assert any(row.get("train/fkd", 0) > 0 for row in log), log
    capsys.readouterr()
    student = tmp_path / "fokd" / "last.pt"
    ev = ["eval", "--data", data, "--ckpt", str(teacher), "--ckpt", str(student), "--json"]
    assert main([*ev, "--quiet", "--cache-dir", str(tmp_path / "cache")]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert set(rows) == {"teacher/last.pt", "fokd/last.pt"}
    assert all(row["minFDE_6"] > 0 for row in rows.values())
    png = tmp_path / "pred.png"
    plot = ["plot", "predictions", data, "--ckpt", str(teacher), "--ckpt", str(student)]
    assert main([*plot, "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
