from pathlib import Path

import numpy as np

from nerfrl.plots import PAPER_COLOURS, MethodCurve, colours, linestyle, plot_methods, plot_run


def test_paper_colours_and_a_distinct_colour_for_every_curve_of_a_crowded_figure() -> None:
    """The door table's figure holds 15 curves, width variants beside the paper's methods."""
    assert colours(["NeRF-RL comp.+field (standardised)"]) == [(1.0, 43 / 255, 10 / 255)]
    assert PAPER_COLOURS["Keypoints"] == (243, 167, 18)
    assert len(set(PAPER_COLOURS.values())) == len(PAPER_COLOURS)
    methods = [*PAPER_COLOURS, *(f"NeRF-RL comp.+image, width {w}" for w in range(12))]
    assert len(set(colours(methods))) == len(methods)
    assert colours(methods)[0] == colours(["NeRF-RL comp.+field"])[0]  # the paper's row keeps it


def test_a_variant_takes_its_paper_colour_where_the_figure_lacks_the_method() -> None:
    """The width-8 figure has no plain comp.+image row: its width-8 row takes that colour, not
    the untrained one, and a figure that has the plain row keeps it there."""
    nerf = tuple(c / 255 for c in PAPER_COLOURS["NeRF-RL comp.+image"])
    w8 = [
        "NeRF-RL comp.+image, untrained, width 8 (standardised)",
        "NeRF-RL comp.+image, width 8 (standardised)",
        "Conv. Autoencoder, c, width 8",
    ]
    got = colours(w8)
    assert got[1] == nerf and got[0] != nerf
    assert got[2] == tuple(c / 255 for c in PAPER_COLOURS["Conv. Autoencoder, c"])
    assert nerf not in colours(["NeRF-RL comp.+image", *w8[:2]])[1:]
    assert len(set(colours(["NeRF-RL comp.+image", *w8]))) == 4


def test_line_styles_part_the_nerf_rows_from_baselines_of_the_same_colour() -> None:
    """comp.+image and Multi-CURL share the paper's green: solid against dashed."""
    assert linestyle("NeRF-RL comp.+image, width 8 (standardised)") == "-"
    assert linestyle("Multi-CURL (standardised)") == "--"
    assert linestyle("Conv. Autoencoder, c, width 8") == "--"
    states = ("Keypoints", "Random", "Pose", "Keypoints, n_steps 512", "Pose, 8 envs")
    assert [linestyle(m) for m in states] == [":"] * 5


def test_figures_are_written(tmp_path: Path) -> None:
    s = np.array([0, 1, 2])
    c = MethodCurve(
        "CURL", s, np.array([0, 0.5, 1]), np.array([0, 0.4, 0.9]), np.array([0, 0.6, 1]), 3
    )
    paths = plot_methods([c], tmp_path / "fig", "push")
    assert [p.suffix for p in paths] == [".png", ".svg", ".pdf"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert "CURL (n=3)" in (tmp_path / "fig.svg").read_text()
    png = plot_run([0, 1], [0.0, 1.0], [0.0, 2.0], tmp_path / "run.png", "t")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_plot_splits_draws_a_panel_per_method(tmp_path: Path) -> None:
    from nerfrl.plots import plot_splits

    seeds = {s: (np.array([0, 64, 128]), np.array([0.0, 0.5, 1.0 - s / 4])) for s in range(2)}
    curves = {m: {"train shapes": seeds, "test shapes": seeds} for m in ("A", "B", "C")}
    paths = plot_splits(curves, tmp_path / "splits", "t")
    assert [p.suffix for p in paths] == [".png", ".svg"]
    from PIL import Image

    width, height = Image.open(paths[0]).size
    assert width > 2.5 * height  # three panels side by side
