"""Stage `compare`: learning curves of several ppo runs, grouped by method across seeds.

Per environment, one curve per method: mean success over seeds against environment steps with a
68% confidence band (as the paper's figures), as PNG, SVG and PDF. Per (env, method) a table of
final success, area under the curve and the IQM of final success over seeds with a stratified
bootstrap CI, also at each step of `at_steps` that all of a method's runs reach. Artifact:
curves_<env>.{png,svg,pdf}, curves.csv, summary.csv, summary.md, and runs.csv: the curve file,
every run's own curve with the ids of its lineage, which `nerfrl run` publishes beside a study's
tables and pools with the curve files of stores that no longer exist (`pool`).
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from nerfrl.errors import ConfigError, check_fields
from nerfrl.names import other_width, ppo_setting, variant_label

if TYPE_CHECKING:
    import numpy as np

    from nerfrl.models.records import EncoderInfo

VERSION = 6  # 6: runs.csv names each run's lineage
INPUTS: dict[str, str] = {"runs": "ppo"}
"""A variable number of ppo artifacts, passed as inputs "runs.0", "runs.1", ..."""
SUMMARY = ("confidence",)


@dataclass(frozen=True)
class Config:
    confidence: float = 0.68
    """Band of the mean curve (paper: 68%)."""
    ci: float = 0.95
    """Confidence of the IQM's bootstrap interval."""
    resamples: int = 2000
    """Bootstrap resamples."""
    seed: int = 0
    """Seeds the bootstrap."""
    at_steps: tuple[int, ...] = ()
    """Steps at which the table also gives each method's IQM (the paper's checkpoints)."""

    def __post_init__(self) -> None:
        check_fields(
            self, positive=("confidence", "ci", "resamples"), nonnegative=("seed", "at_steps")
        )
        if not (self.confidence < 1 and self.ci < 1):
            raise ConfigError(
                f"compare: confidence = {self.confidence}, ci = {self.ci}; "
                "valid: both strictly between 0 and 1"
            )


PRESETS: dict[str, dict[str, Any]] = {"tiny": {"resamples": 200}, "cpu": {}, "paper": {}}


LINEAGE = ("ppo", "encoder", "pretrain", "data")
"""The ids a curve file names for each run: the ppo run, its frozen encoder, the pretrain and
the dataset that encoder came from (empty for state runs and for files written before v6)."""


@dataclass(frozen=True)
class Run:
    env: str
    method: str
    seed: int
    steps: np.ndarray
    success: np.ndarray
    lineage: tuple[str, str, str, str] = ("", "", "", "")
    """The ids of LINEAGE, in its order."""


def env_variant(config: dict[str, object]) -> str:
    """The figure a run belongs in: `push`, or `push-single` for the single-shape variant (the
    paper plots those apart; e.g. keypoints exist for push only there, its reward needs colour)."""
    single = bool(config.get("single_shape")) or config.get("state") == "pose"
    return f"{config['env']}-single" if single else str(config["env"])


def label(info: Any, encoder: EncoderInfo | None) -> str:
    """A run's method as figures and tables name it (nerfrl.names.variant_label): the paper's
    name, untrained for an encoder frozen before any training (`pretrain --epochs 0`), the
    width of a convnet of another width than the first tables' 32, a PPO setting other than
    SB3's defaults, standardised for latents standardised by the dataset statistics, so those
    runs never pool with the others."""
    return variant_label(
        info.method,
        untrained=encoder is not None and encoder.config.get("epochs") == 0,
        width=other_width(encoder.config) if encoder is not None else None,
        standardised=info.state is None and info.normalize,
        setting=ppo_setting(info.config),
    )


def by_epoch(labels: list[str], epochs: list[int | None]) -> list[str]:
    """Where one method's runs use encoders frozen at different epochs (the reconstruction-
    quality study), each epoch becomes its own method, named ", epoch N"; otherwise as given."""
    seen: dict[str, set[int | None]] = {}
    for name, epoch in zip(labels, epochs, strict=True):
        seen.setdefault(name, set()).add(epoch)
    return [
        f"{name}, epoch {epoch}" if len(seen[name]) > 1 else name
        for name, epoch in zip(labels, epochs, strict=True)
    ]


def load_runs(inputs: dict[str, Path]) -> list[Run]:
    """Runs in the order of their slot index ("runs.0", "runs.1", ...; a lone "runs" too); the
    runs' own lineage ("runs.0.encoder", ...) is not read."""
    import numpy as np

    from nerfrl.models.records import EncoderInfo
    from nerfrl.rl.policy import PolicyInfo

    slots = {
        int(m.group(1) or 0): key for key in inputs if (m := re.fullmatch(r"runs(?:\.(\d+))?", key))
    }
    runs = []  # (policy info, its encoder's info or None, curve)
    for _, key in sorted(slots.items()):
        d = Path(inputs[key])
        encoder = inputs.get(f"{key}.encoder")
        runs.append(
            (
                PolicyInfo.read(d),
                None if encoder is None else EncoderInfo.read(encoder),
                json.loads((d / "curve.json").read_text()),
            )
        )
    if not runs:
        raise ValueError("compare needs at least one ppo run")
    names = by_epoch(
        [label(info, enc) for info, enc, _ in runs],
        [None if enc is None else enc.checkpoint for _, enc, _ in runs],
    )
    keys = [key for _, key in sorted(slots.items())]
    return [
        Run(
            env_variant(info.config),
            name,
            int(info.config["seed"]),
            np.array([p["step"] for p in curve], dtype=np.float64),
            np.array([p["success_rate"] for p in curve], dtype=np.float64),
            _lineage(inputs, key),
        )
        for (info, _, curve), name, key in zip(runs, names, keys, strict=True)
    ]


def _lineage(inputs: dict[str, Path], key: str) -> tuple[str, str, str, str]:
    """The LINEAGE ids of the run in slot `key` (artifact folders are named by their id)."""
    slots = (key, f"{key}.encoder", f"{key}.encoder.pretrain", f"{key}.encoder.pretrain.data")
    ids = [Path(inputs[s]).name if s in inputs else "" for s in slots]
    return ids[0], ids[1], ids[2], ids[3]


def align(runs: list[Run]) -> tuple[np.ndarray, np.ndarray]:
    """Success of each run on a common step grid: the union of their evaluation steps within the
    range all runs cover, linearly interpolated (exact when runs share their eval steps).

    -> (steps [points], success [runs, points]).
    """
    import numpy as np

    lo = max(r.steps[0] for r in runs)
    hi = min(r.steps[-1] for r in runs)
    grid = np.unique(np.concatenate([r.steps for r in runs]))
    grid = grid[(grid >= lo) & (grid <= hi)]
    return grid, np.stack([np.interp(grid, r.steps, r.success) for r in runs])


def method_order(methods: set[str]) -> list[str]:
    """The paper's order of methods, each before its variants (standardised, untrained)."""
    from nerfrl.plots import PAPER_COLOURS

    ranked = list(PAPER_COLOURS)

    def key(m: str) -> tuple[int, str]:
        base = next((p for p in ranked if m.startswith(p)), None)
        return (ranked.index(base) if base else len(ranked), m)

    return sorted(methods, key=key)


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Group runs by (env, method), draw mean curves with bands and write the tables."""
    runs = load_runs(inputs)
    write_runs(out_dir / "runs.csv", runs)
    return summarise(cfg, runs, out_dir)


RUN_FIELDS = ("env", "method", "seed", "step", "success")
"""The columns of a curve file (runs.csv) before the lineage; files of compare v5 and older
have only these."""


def write_runs(path: Path, runs: list[Run]) -> None:
    """The curve file: one row per run and evaluation step (RUN_FIELDS, then LINEAGE)."""
    _write_csv(
        path,
        [
            {"env": r.env, "method": r.method, "seed": r.seed, "step": int(s), "success": float(v)}
            | dict(zip(LINEAGE, r.lineage, strict=True))
            for r in runs
            for s, v in zip(r.steps, r.success, strict=True)
        ],
    )


def read_runs(path: Path) -> list[Run]:
    """The runs of a curve file, in their order of first appearance; a file without the
    lineage columns (written before they existed) gives runs with empty lineage."""
    import numpy as np

    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or tuple(rows[0]) not in (RUN_FIELDS, RUN_FIELDS + LINEAGE):
        raise ValueError(
            f"{path}: not a curve file (columns {', '.join(RUN_FIELDS + LINEAGE)}, "
            "the last four optional)"
        )
    curves: dict[tuple[str, str, int], list[tuple[int, float]]] = {}
    lineage: dict[tuple[str, str, int], tuple[str, str, str, str]] = {}
    for r in rows:
        key = (r["env"], r["method"], int(r["seed"]))
        curves.setdefault(key, []).append((int(r["step"]), float(r["success"])))
        ids = [r.get(k, "") for k in LINEAGE]
        lineage[key] = (ids[0], ids[1], ids[2], ids[3])
    return [
        Run(
            env,
            method,
            seed,
            np.array([s for s, _ in c], np.float64),
            np.array([v for _, v in c], np.float64),
            lineage[(env, method, seed)],
        )
        for (env, method, seed), c in curves.items()
    ]


def pool(files: Sequence[Path], runs: Sequence[Run] = ()) -> tuple[list[Run], list[str]]:
    """Every run of the curve files and then of `runs`, one per (env, method, seed): where two
    meet, the later one is kept. -> (runs, one line per replaced run)."""
    kept: dict[tuple[str, str, int], Run] = {}
    notes = []
    for source, group in [*((str(p), read_runs(p)) for p in files), ("this store", list(runs))]:
        for r in group:
            key = (r.env, r.method, r.seed)
            if key in kept:
                notes.append(f"{source} replaces {r.env} / {r.method} / seed {r.seed}")
            kept[key] = r
    return list(kept.values()), notes


def summarise(cfg: Config, runs: list[Run], out_dir: Path) -> dict[str, float | int | str]:
    """The figures and tables of `runs` (from the store or from runs.csv files) in out_dir."""
    import numpy as np

    from nerfrl.plots import MethodCurve, plot_methods
    from nerfrl.rl.stats import auc, iqm, mean_band, stratified_bootstrap_ci

    curve_rows: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    for env in sorted({r.env for r in runs}):
        curves = []
        common = min(r.steps[-1] for r in runs if r.env == env)  # every method ran this far
        for method in method_order({r.method for r in runs if r.env == env}):
            group = [r for r in runs if r.env == env and r.method == method]
            steps, success = align(group)
            mean, low, high = mean_band(success, cfg.confidence)
            curves.append(MethodCurve(method, steps, mean, low, high, len(group)))
            curve_rows += [
                {
                    "env": env,
                    "method": method,
                    "step": int(s),
                    "mean": m,
                    "low": a,
                    "high": b,
                    "runs": len(group),
                }
                for s, m, a, b in zip(steps, mean, low, high, strict=True)
            ]
            final = success[:, -1]
            areas = np.array([auc(steps, s) for s in success])
            point, ci_lo, ci_hi = stratified_bootstrap_ci(
                [final], iqm, cfg.ci, cfg.resamples, cfg.seed
            )
            at_point, at_lo, at_hi = _iqm_at_step(cfg, group, common)
            rows.append(
                {
                    "env": env,
                    "method": method,
                    "runs": len(group),
                    "seeds": " ".join(str(r.seed) for r in group),
                    "final_step": int(steps[-1]),
                    "final_success": float(mean[-1]),
                    "final_low": float(low[-1]),
                    "final_high": float(high[-1]),
                    "auc": float(areas.mean()),
                    "iqm_final": point,
                    "iqm_low": ci_lo,
                    "iqm_high": ci_hi,
                    "common_step": int(common),
                    "iqm_common": at_point,
                    "iqm_common_low": at_lo,
                    "iqm_common_high": at_hi,
                }
                | _iqm_at(cfg, group)
            )
        plot_methods(curves, out_dir / f"curves_{env}", env, cfg.confidence)
    _write_csv(out_dir / "curves.csv", curve_rows)
    _write_csv(out_dir / "summary.csv", rows)
    (out_dir / "summary.md").write_text(_markdown(rows, cfg))
    best = max(rows, key=lambda r: r["iqm_final"])
    return {
        "runs": len(runs),
        "methods": len({r.method for r in runs}),
        "best_method": best["method"],
        "best_iqm_final": best["iqm_final"],
    }


def _iqm_at_step(cfg: Config, group: list[Run], step: float) -> tuple[float, float, float]:
    """IQM over the runs of their success at `step` (interpolated), with its bootstrap CI."""
    import numpy as np

    from nerfrl.rl.stats import iqm, stratified_bootstrap_ci

    at = np.array([np.interp(step, r.steps, r.success) for r in group])
    return stratified_bootstrap_ci([at], iqm, cfg.ci, cfg.resamples, cfg.seed)


def _iqm_at(cfg: Config, group: list[Run]) -> dict[str, float]:
    """IQM and interval at each of `at_steps` (NaN where a run stops short of it)."""
    out: dict[str, float] = {}
    for step in cfg.at_steps:
        point = lo = hi = float("nan")
        if all(r.steps[0] <= step <= r.steps[-1] for r in group):
            point, lo, hi = _iqm_at_step(cfg, group, step)
        out |= {f"iqm_{step}": point, f"iqm_{step}_low": lo, f"iqm_{step}_high": hi}
    return out


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _markdown(rows: list[dict[str, Any]], cfg: Config) -> str:
    band, ci = round(cfg.confidence * 100), round(cfg.ci * 100)
    at = "".join(f" IQM at {s:,} | " for s in cfg.at_steps)
    lines = [
        f"| env | method | runs | final step | final success (mean, {band}% CI) | AUC | "
        f"IQM final ({ci}% CI) | step all ran to | IQM there ({ci}% CI) |{at}",
        "|---|---|---|---|---|---|---|---|---|" + "---|" * len(cfg.at_steps),
    ]
    for r in rows:
        cells = "".join(
            " – |"
            if r[f"iqm_{s}"] != r[f"iqm_{s}"]
            else f" {r[f'iqm_{s}']:.3f} [{r[f'iqm_{s}_low']:.3f}, {r[f'iqm_{s}_high']:.3f}] |"
            for s in cfg.at_steps
        )
        lines.append(
            f"| {r['env']} | {r['method']} | {r['runs']} | {r['final_step']} | "
            f"{r['final_success']:.3f} [{r['final_low']:.3f}, {r['final_high']:.3f}] | "
            f"{r['auc']:.3f} | {r['iqm_final']:.3f} [{r['iqm_low']:.3f}, "
            f"{r['iqm_high']:.3f}] | {r['common_step']} | {r['iqm_common']:.3f} "
            f"[{r['iqm_common_low']:.3f}, {r['iqm_common_high']:.3f}] |{cells}"
        )
    return "\n".join(lines) + "\n"
