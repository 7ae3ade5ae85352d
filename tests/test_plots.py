from pathlib import Path

import numpy as np

from nerfrl.plots import PAPER_COLOURS, MethodCurve, colours, plot_methods, plot_run


def test_paper_colours_and_a_distinct_colour_for_every_curve_of_a_crowded_figure() -> None:
    """The door table's figure holds 15 curves, width variants beside the paper's methods."""
    assert colours(["NeRF-RL comp.+field (standardised)"]) == [(1.0, 43 / 255, 10 / 255)]
    assert PAPER_COLOURS["Keypoints"] == (243, 167, 18)
    assert len(set(PAPER_COLOURS.values())) == len(PAPER_COLOURS)
    methods = [*PAPER_COLOURS, *(f"NeRF-RL comp.+image, width {w}" for w in range(12))]
    assert len(set(colours(methods))) == len(methods)


def test_figures_are_written(tmp_path: Path) -> None:
    s = np.array([0, 1, 2])
    c = MethodCurve("CURL", s, np.array([0, 0.5, 1]), np.array([0, 0.4, 0.9]),
                    np.array([0, 0.6, 1]), 3)
    paths = plot_methods([c], tmp_path / "fig", "push")
    assert [p.suffix for p in paths] == [".png", ".svg", ".pdf"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert "CURL (n=3)" in (tmp_path / "fig.svg").read_text()
    png = plot_run([0, 1], [0.0, 1.0], [0.0, 2.0], tmp_path / "run.png", "t")
    assert png.read_bytes()[:4] == b"\x89PNG"
