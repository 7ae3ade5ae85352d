"""Learning-curve figures: one run's curve (ppo artifact) and methods compared (paper figures)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nerfrl.names import METHODS, STANDARDISED

PAPER_COLOURS: dict[str, tuple[int, int, int]] = {
    m.label: m.colour for m in METHODS.values() if not m.untrained
}
"""Method label -> RGB of the paper's legends (nerfrl.names.METHODS)."""
_SPARE = [
    (227, 119, 194),
    (140, 86, 75),
    (188, 189, 34),
    (23, 190, 207),
    (31, 119, 180),
    (255, 127, 14),
    (174, 199, 232),
    (255, 152, 150),
    (197, 176, 213),
    (199, 199, 199),
    (219, 219, 141),
    (158, 218, 229),
    (57, 59, 121),
    (140, 162, 82),
    (189, 158, 57),
]
"""Colours of the variants one figure holds beside the paper's methods (widths, untrained)."""


def colours(methods: Sequence[str]) -> list[tuple[float, float, float]]:
    """Matplotlib colour of each method of one figure: a method of the paper keeps its legend's
    colour (a standardised run too); where the figure lacks a paper method, its variant with the
    shortest name (", width 8" before ", untrained, width 8") takes that colour; every other
    label takes the next spare colour that no curve of the figure has, so no two curves share
    one while the spares last."""
    names = [m.removesuffix(STANDARDISED) for m in methods]
    paper = [PAPER_COLOURS.get(n) for n in names]
    for base, rgb in PAPER_COLOURS.items():
        variants = [i for i, n in enumerate(names) if n.startswith(base + ", ")]
        if rgb not in paper and variants:
            paper[min(variants, key=lambda i: len(names[i]))] = rgb
    spare = iter([c for c in _SPARE if c not in paper])
    rgbs = [
        rgb if rgb is not None else next(spare, _SPARE[i % len(_SPARE)])
        for i, rgb in enumerate(paper)
    ]
    return [(r / 255, g / 255, b / 255) for r, g, b in rgbs]


_STATE_LABELS = frozenset(m.label for m in METHODS.values() if m.state)


def linestyle(method: str) -> str:
    """Matplotlib line style of a method: NeRF-RL rows solid, the other learned encoders dashed,
    state baselines (keypoints, pose, random) dotted, so that curves of one colour family (the
    paper's greens: comp.+image, Multi-CURL) stay apart."""
    if method.startswith("NeRF-RL"):
        return "-"
    base = method.removesuffix(STANDARDISED)
    return ":" if any(base == s or base.startswith(s + ", ") for s in _STATE_LABELS) else "--"


@dataclass(frozen=True)
class MethodCurve:
    """Mean success over runs with its confidence band, on a shared step grid."""

    method: str
    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    runs: int


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(
    steps: Sequence[int], success: Sequence[float], returns: Sequence[float], path: Path, title: str
) -> Path:
    """One run's learning curve: success rate and mean return against environment steps."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(8, 3), constrained_layout=True)
    a.plot(steps, success, marker="o", ms=3)
    a.set(xlabel="environment steps", ylabel="success rate", ylim=(-0.02, 1.02))
    b.plot(steps, returns, marker="o", ms=3, color="tab:orange")
    b.set(xlabel="environment steps", ylabel="mean return")
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_methods(
    curves: Sequence[MethodCurve], stem: Path, title: str, confidence: float = 0.68
) -> list[Path]:
    """Mean success vs steps with a shaded band per method, written as PNG, SVG and PDF."""
    plt = _pyplot()
    crowded = len(curves) > 6  # the legend goes beside the axes, not over the curves
    fig, ax = plt.subplots(figsize=(10 if crowded else 6, 4), constrained_layout=True)
    for c, col in zip(curves, colours([c.method for c in curves]), strict=True):
        ax.plot(
            c.steps,
            c.mean,
            color=col,
            ls=linestyle(c.method),
            lw=1.8,
            label=f"{c.method} (n={c.runs})",
        )
        ax.fill_between(c.steps, c.low, c.high, color=col, alpha=0.25, lw=0)
    ax.set(xlabel="environment steps", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    ax.legend(
        fontsize=8,
        title=f"mean, {round(confidence * 100)}% CI",
        title_fontsize=8,
        **({"loc": "upper left", "bbox_to_anchor": (1.01, 1.0)} if crowded else {}),
    )
    ax.grid(alpha=0.3)
    paths = [stem.with_suffix(s) for s in (".png", ".svg", ".pdf")]
    for p in paths:
        fig.savefig(p, dpi=150)
    plt.close(fig)
    return paths


def plot_splits(
    curves: dict[str, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]], stem: Path, title: str
) -> list[Path]:
    """One panel per method: its success on each shape split against steps, the mean over seeds
    as a line, each seed thin (curves: method -> split label -> seed -> (steps, success)),
    written as PNG and SVG."""
    plt = _pyplot()
    n = len(curves)
    fig, axes = plt.subplots(
        1, n, figsize=(3.2 * n, 3.2), sharey=True, squeeze=False, constrained_layout=True
    )
    from matplotlib.ticker import FuncFormatter

    for ax, (method, splits) in zip(axes[0], curves.items(), strict=True):
        for (split, seeds), col in zip(splits.items(), ("tab:blue", "tab:red"), strict=False):
            grid = sorted({int(s) for steps, _ in seeds.values() for s in steps})
            rows = [np.interp(grid, steps, success) for steps, success in seeds.values()]
            for steps, success in seeds.values():
                ax.plot(steps, success, color=col, lw=0.6, alpha=0.4)
            ax.plot(grid, np.mean(rows, 0), color=col, lw=1.8, label=f"{split} (n={len(rows)})")
        ax.set(title=method, xlabel="environment steps", ylim=(-0.02, 1.02))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0"))
        ax.title.set_fontsize(8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    axes[0][0].legend(fontsize=7, title="mean; thin: each seed", title_fontsize=7, loc="upper left")
    fig.suptitle(title)
    paths = [stem.with_suffix(s) for s in (".png", ".svg")]
    for p in paths:
        fig.savefig(p, dpi=130)
    plt.close(fig)
    return paths
