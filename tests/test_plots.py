from pathlib import Path

import numpy as np

from nerfrl.plots import PAPER_COLOURS, MethodCurve, colour, plot_methods, plot_run


def test_paper_colours_and_spares() -> None:
    assert colour("NeRF-RL comp.+field") == (1.0, 43 / 255, 10 / 255)
    assert PAPER_COLOURS["Keypoints"] == (243, 167, 18)
    assert colour("something new", 0) != colour("something new", 1)
    assert len(set(PAPER_COLOURS.values())) == len(PAPER_COLOURS)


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
