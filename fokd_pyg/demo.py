"""``fokd demo``: the main job on the embedded default, the synthetic town.

It needs no download: it generates a town dataset, prints its statistics (the map
matters: map-aware oracle vs. constant velocity) and draws a scene.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["run_demo"]


def run_demo(out: Path, scenes: int | None = None, seed: int = 0, quick: bool = False) -> dict:
    """Run the demo into folder ``out``; returns what it printed as a dict."""
    from fokd_pyg.data.stats import format_stats, scene_stats
    from fokd_pyg.data.synthetic import SyntheticTown

    out.mkdir(parents=True, exist_ok=True)
    num = scenes if scenes is not None else (40 if quick else 400)
    town = SyntheticTown(scenes=num, seed=seed)
    print(f"== synthetic town: {num} scenes (seed {seed}) ==")
    stats = scene_stats(town, progress=not quick)
    print(format_stats(stats))
    result: dict = {"stats": stats}
    try:
        from fokd_pyg.viz import plot_scene

        path = plot_scene(town[0], out / "scene.png")
        print(f"wrote {path}")
        result["plot"] = str(path)
    except ImportError as exc:
        print(f"(no plot: {exc})")
    return result
