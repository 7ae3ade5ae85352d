"""A study's published tables besides its curves: what each encoder learned (representation),
the mask-perturbation evaluations, and the two joined per method (table.md).

Each is kept as a data file (CSV, one row per encoder or per evaluation, with the ids it came
from) that later publishing pools with this store's rows, as curve files are pooled: a study runs
over several machines whose stores are gone. The markdown tables are drawn from those files.
"""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from nerfrl.experiment.plan import Plan
from nerfrl.names import STANDARDISED, method_label, other_width, variant_label
from nerfrl.stages.compare import label as run_label
from nerfrl.stages.compare import method_order
from nerfrl.store import Store

REPRESENTATION = (
    "encoder",
    "steps",
    "train_minutes",
    "last_epoch",
    "psnr",
    "gain",
    "full_psnr",
    "probes",
    "per_target",
    "pretrain",
    "freeze",
    "data",
    "probe_data",
)
"""representation.csv's columns: the table's cells as printed, then the ids they came from."""
REPRESENTATION_HEADER = (
    "| encoder | steps | train min (measured) | last epoch "
    "| loss-region PSNR (mean image; contrastive: held-out top-1) | gain "
    "| full PSNR (mean) | probes on another seed: mlp / knn / linear mean R^2 "
    "| per target (mlp) |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
)
LEVELS = ("none", "low", "high")
MASKS = ("method", "seed", "level", "success", "ppo", "eval")
"""mask-perturbation.csv's columns: one evaluation of a policy's best checkpoint."""
SPLITS = ("method", "seed", "shapes", "checkpoint", "step", "success", "ppo", "eval")
"""shape-splits.csv's columns: one evaluation of a policy's checkpoint on a shape split; its
checkpoint is the table's (best) or "curve" (a point of a learning curve, at `step`)."""


def read_csv(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and tuple(rows[0]) != tuple(columns):
        raise ValueError(f"{path}: columns {', '.join(rows[0])}; expected {', '.join(columns)}")
    return rows


def write_csv(path: Path, rows: Iterable[dict[str, Any]], columns: Sequence[str]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns))
        writer.writeheader()
        writer.writerows(rows)


def pooled(path: Path, new: list[dict[str, Any]], columns: Sequence[str], key: Sequence[str]):
    """The rows of the data file at `path` (if any), each row of `new` replacing the one with
    its `key`, then new keys in their order; written back to `path`."""
    rows = {tuple(r[k] for k in key): r for r in (read_csv(path, columns) if path.exists() else [])}
    for r in new:
        rows[tuple(str(r[k]) for k in key)] = {k: str(v) for k, v in r.items()}
    out = list(rows.values())
    if out:
        write_csv(path, out, columns)
    return out


# ---- representation -----------------------------------------------------------------------------
def _names(params: dict[str, Any]) -> tuple[str, str]:
    """An encoder's row name as compare names its runs (method, untrained, a convnet width other
    than 32) and the tag of its figures' file names."""
    width, untrained = other_width(params), params["epochs"] == 0
    name = variant_label(method_label(params["encoder"], params["decoder"]), untrained, width)
    tag = (
        ("field-" if params["encoder"] == "field" else "")
        + params["decoder"]
        + ("-untrained" if untrained else "")
        + (f"-width{width}" if width else "")
    )
    return name, tag


def representation_rows(plan: Plan, store: Store, out: Path) -> list[dict[str, Any]]:
    """One row per built pretrain node of the plan with a built freeze that scored its probes on
    the plan's probe dataset; copies each one's figures (time to quality, reconstructions)."""
    rows = []
    for frz in (n for n in plan.nodes if n.stage == "freeze" and "probe" in n.inputs):
        pre = frz.inputs["pretrain"]
        a, f = store.find("pretrain", pre.id), store.find("freeze", frz.id)
        if a is None or f is None:
            continue
        m, probes = a.manifest["metrics"], json.loads((f.path / "probes.json").read_text())
        name, tag = _names(a.manifest["params"])
        ran = json.loads((a.path / "checkpoints" / "index.json").read_text())["last"]
        if "psnr_region" in m:
            psnr = f"{m['psnr_region']:.1f} ({m['mean_psnr_region']:.1f})"
            gain, full = (
                f"{m['psnr_region_gain']:+.1f}",
                f"{m['psnr_full']:.1f} ({m['mean_psnr_full']:.1f})",
            )
        elif "val_accuracy" in m:
            psnr, gain, full = (
                f"top-1 {m['val_accuracy']:.2f} (chance {m['val_chance']:.2f})",
                "-",
                "-",
            )
        else:
            psnr, gain, full = "-", "-", "-"
        rows.append(
            {
                "encoder": name,
                "steps": m["steps"],
                "train_minutes": f"{m['train_minutes']:.1f}",
                "last_epoch": ran,
                "psnr": psnr,
                "gain": gain,
                "full_psnr": full,
                "probes": " / ".join(
                    f"{probes.get(f'other_{k}_r2_mean', float('nan')):.2f}"
                    for k in ("mlp", "knn", "linear")
                ),
                "per_target": ", ".join(
                    f"{k[len('other_mlp_') :]} {v:.2f}"
                    for k, v in probes.items()
                    if k.startswith("other_mlp_") and not k.endswith("_mean")
                ),
                "pretrain": pre.id,
                "freeze": frz.id,
                "data": pre.inputs["data"].id,
                "probe_data": frz.inputs["probe"].id,
            }
        )
        if (a.path / "quality.png").exists():
            shutil.copy(a.path / "quality.png", out / f"quality_{tag}.png")
        grids = sorted((a.path / "grids").glob("*.png"))
        if grids:
            shutil.copy(grids[-1], out / f"recon_{tag}.png")
    return rows


def representation_md(rows: list[dict[str, str]]) -> str:
    cells = REPRESENTATION[:9]
    body = "".join("| " + " | ".join(r[c] for c in cells) + " |\n" for r in rows)
    return REPRESENTATION_HEADER + body


# ---- mask perturbation --------------------------------------------------------------------------
def eval_rows(plan: Plan, store: Store, kind: str) -> list[dict[str, Any]]:
    """One row per built eval node of the plan on all shapes with an encoder's policy (kind
    "level": MASKS' columns) or on a shape split, with no mask perturbation (kind "shapes":
    SPLITS' columns)."""
    rows = []
    for n in (n for n in plan.nodes if n.stage == "eval"):
        a = store.find("eval", n.id)
        policy = n.inputs["policy"]
        run = store.find("ppo", policy.id)
        if a is None or run is None:
            continue
        if kind == "level" and (n.curve or "encoder" not in policy.inputs or n.cfg.shapes != "all"):
            continue
        if kind == "shapes" and n.cfg.mask_perturb != "none":
            continue
        result = json.loads((a.path / "eval.json").read_text())
        row = {"method": _run_method(store, run.path), "seed": policy.cfg.seed}
        if kind == "level":
            row["level"] = n.cfg.mask_perturb
        else:
            row |= {
                "shapes": n.cfg.shapes,
                "checkpoint": "curve" if n.curve else n.cfg.checkpoint,
                "step": result["checkpoint_step"],
            }
        rows.append(row | {"success": result["success_rate"], "ppo": policy.id, "eval": n.id})
    return rows


def _run_method(store: Store, ppo_dir: Path) -> str:
    """The method of a ppo run as compare labels it."""
    from nerfrl.models.records import EncoderInfo
    from nerfrl.rl.policy import PolicyInfo

    info = PolicyInfo.read(ppo_dir)
    run = store.get(ppo_dir.name)
    frozen = store.lineage(run).get("encoder")
    return run_label(info, None if frozen is None else EncoderInfo.read(frozen.path))


def mask_md(rows: list[dict[str, str]]) -> str:
    """Per method and level the mean over the seeds measured there, then each seed's value."""
    methods: dict[str, dict[int, dict[str, float]]] = {}
    for r in rows:
        methods.setdefault(r["method"], {}).setdefault(int(r["seed"]), {})[r["level"]] = float(
            r["success"]
        )
    lines = [
        "| method | seeds | " + " | ".join(f"{lv} perturbation" for lv in LEVELS) + " |",
        "| --- | --- |" + " --- |" * len(LEVELS),
    ]
    for name, by_seed in methods.items():
        seeds = sorted(by_seed)
        cells = []
        for level in LEVELS:
            values = [by_seed[s].get(level) for s in seeds]
            got = [v for v in values if v is not None]
            cells.append(
                "–"
                if not got
                else f"{sum(got) / len(got):.2f} ("
                + ", ".join("–" if v is None else f"{v:.2f}" for v in values)
                + ")"
            )
        lines.append(f"| {name} | {' '.join(map(str, seeds))} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---- the joined table ---------------------------------------------------------------------------
def joined_md(summary_csv: Path, rep: list[dict[str, str]], at: Sequence[int]) -> str:
    """One row per method of the pooled summary: its encoder's report and probes beside its
    IQM at each step of `at` and AUC (state rows show dashes for the representation)."""
    with summary_csv.open(newline="") as f:
        summary = [
            {k: v if k in ("env", "method", "seeds") else float(v) for k, v in r.items()}
            for r in csv.DictReader(f)
        ]
    by_name = {r["encoder"]: r for r in rep}
    steps = " | ".join(f"IQM at {s:,} (95% CI)" for s in at)
    lines = [
        f"| method | seeds | report | probes (mlp R^2, other seed) | {steps} | AUC |",
        "| --- " * (5 + len(at)) + "|",
    ]
    several = len({row["env"] for row in summary}) > 1  # push beside push-single: name the env
    for row in summary:
        method = row["method"].removesuffix(STANDARDISED)
        r = by_name.get(method)
        report = (
            "-"
            if r is None
            else (r["psnr"].split(" (")[0] if r["psnr"].startswith("top-1") else f"{r['gain']} dB")
        )
        probes = r["probes"].split(" / ")[0] if r else "-"
        iqm = " | ".join(
            "-"
            if row[f"iqm_{s}"] != row[f"iqm_{s}"]
            else f"{row[f'iqm_{s}']:.2f} [{row[f'iqm_{s}_low']:.2f}, {row[f'iqm_{s}_high']:.2f}]"
            for s in at
        )
        name = f"{method} ({row['env']})" if several else method
        lines.append(
            f"| {name} | {len(str(row['seeds']).split())} | {report} | {probes} | {iqm} "
            f"| {row['auc']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def splits_md(rows: list[dict[str, str]], ci: float = 0.95, resamples: int = 2000) -> str:
    """Per method: the IQM over seeds of best-checkpoint success on each split, with its
    bootstrap interval, and the drop from train to test shapes (per seed, then IQM)."""
    import numpy as np

    from nerfrl.rl.stats import iqm, stratified_bootstrap_ci

    methods: dict[str, dict[str, dict[int, float]]] = {}
    for r in (r for r in rows if r["checkpoint"] != "curve"):
        methods.setdefault(r["method"], {}).setdefault(r["shapes"], {})[int(r["seed"])] = float(
            r["success"]
        )
    splits = [s for s in ("train", "test", "all") if any(s in m for m in methods.values())]
    pct = round(ci * 100)
    head = " | ".join(f"{s} shapes, IQM ({pct}% CI)" for s in splits)
    lines = [
        f"| method | seeds | {head} | drop train - test, IQM ({pct}% CI) |",
        "| --- " * (3 + len(splits)) + "|",
    ]

    def cell(values: list[float]) -> str:
        if not values:
            return "-"
        point, lo, hi = stratified_bootstrap_ci([np.array(values)], iqm, ci, resamples, 0)
        return f"{point:.2f} [{lo:.2f}, {hi:.2f}]"

    for name, by_split in methods.items():
        seeds = sorted({s for v in by_split.values() for s in v})
        cells = [cell(list(by_split.get(s, {}).values())) for s in splits]
        both = [
            s for s in seeds if s in by_split.get("train", {}) and s in by_split.get("test", {})
        ]
        drop = cell([by_split["train"][s] - by_split["test"][s] for s in both])
        lines.append(
            f"| {name} | {' '.join(map(str, seeds))} | " + " | ".join(cells) + f" | {drop} |"
        )
    return "\n".join(lines) + "\n"


def split_curves(
    runs: Sequence[Any], rows: list[dict[str, str]]
) -> dict[str, dict[str, dict[int, tuple[Any, Any]]]]:
    """Per method that has curve evaluations: its training-time curve (the shapes PPO trained on)
    from `runs` and, from the "curve" rows of shape-splits, one curve per evaluated split, each
    per seed as (steps, success) (plots.plot_splits draws them)."""
    import numpy as np

    out: dict[str, dict[str, dict[int, tuple[Any, Any]]]] = {}
    points: dict[tuple[str, str, int], list[tuple[int, float]]] = {}
    for r in (r for r in rows if r["checkpoint"] == "curve"):
        key = (r["method"], f"{r['shapes']} shapes", int(r["seed"]))
        points.setdefault(key, []).append((int(r["step"]), float(r["success"])))
    methods = {m for m, _, _ in points}
    for run in runs:
        if run.method in methods:
            panel = out.setdefault(run.method, {}).setdefault("training-time (train shapes)", {})
            panel[run.seed] = (np.asarray(run.steps), np.asarray(run.success))
    for (method, split, seed), pts in sorted(points.items()):
        steps, success = zip(*sorted(pts), strict=True)
        out.setdefault(method, {}).setdefault(split, {})[seed] = (
            np.array(steps),
            np.array(success),
        )
    return {m: out[m] for m in method_order(set(out))}


# ---- the representation on each shape split -----------------------------------------------------
REPORTS = (
    "encoder",
    "checkpoint",
    "shapes",
    "psnr",
    "gain",
    "full_psnr",
    "iou",
    "probes",
    "render",
    "pretrain",
    "data",
)
"""report-splits.csv's columns: one encoder's report on one dataset (its own held-out episodes,
or data it never saw), as printed, then the ids it came from."""


def report_rows(plan: Plan, store: Store) -> list[dict[str, Any]]:
    """One row per built render node with a report: the reconstruction PSNR over the dataset's
    mean image, geometry IoU (3D fields) and the per-object probes' mlp R^2 (held-out episodes
    of the encoder's data, or the probe dataset) of the freeze of the same pretrain."""
    rows = []
    for n in (n for n in plan.nodes if n.stage == "render" and n.cfg.report):
        if (a := store.find("render", n.id)) is None:
            continue
        pre = n.inputs["pretrain"]
        frz = next(
            (
                f
                for f in plan.nodes
                if f.stage == "freeze"
                and f.inputs.get("pretrain") is pre
                and f.cfg.checkpoint == n.cfg.checkpoint
            ),
            None,
        )
        f = None if frz is None else store.find("freeze", frz.id)
        m = a.manifest["metrics"]
        other = "data" in n.inputs
        data = n.inputs["data"] if other else pre.inputs["data"]
        probes = {} if f is None else json.loads((f.path / "probes.json").read_text())
        r2 = probes.get("other_mlp_r2_mean" if other else "heldout_mlp_r2_mean")
        rows.append(
            {
                "encoder": _names(store.find("pretrain", pre.id).manifest["params"])[0],
                "checkpoint": n.cfg.checkpoint,
                "shapes": data.cfg.shapes,
                "psnr": f"{m['report_psnr_region']:.1f} ({m['report_mean_psnr_region']:.1f})",
                "gain": f"{m['report_psnr_region_gain']:+.1f}",
                "full_psnr": f"{m['report_psnr_full']:.1f}",
                "iou": f"{m['report_iou_mean']:.2f}" if "report_iou_mean" in m else "-",
                "probes": "-" if r2 is None else f"{r2:.2f}",
                "render": n.id,
                "pretrain": pre.id,
                "data": data.id,
            }
        )
    return rows


def report_md(rows: list[dict[str, str]]) -> str:
    """One line per encoder and checkpoint, each number on train shapes (its own data's
    held-out episodes) beside the same on test shapes (data it never saw)."""
    by: dict[tuple[str, str], dict[str, dict[str, str]]] = {}
    for r in rows:
        by.setdefault((r["encoder"], r["checkpoint"]), {})[r["shapes"]] = r
    cols = (("psnr", "loss-region PSNR (mean image)"), ("gain", "gain"), ("iou", "geometry IoU"))
    cols += (("probes", "probes (mlp R^2 mean)"),)
    lines = [
        "| encoder | checkpoint | "
        + " | ".join(f"{h}: train / test shapes" for _, h in cols)
        + " |",
        "| --- " * (2 + len(cols)) + "|",
    ]
    for (encoder, ckpt), sides in by.items():
        cells = [
            " / ".join(sides.get(s, {}).get(c, "-") for s in ("train", "test")) for c, _ in cols
        ]
        lines.append(f"| {encoder} | {ckpt} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
