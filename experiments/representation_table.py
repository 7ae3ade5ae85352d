"""Summarise the representation study of experiments/cpu-representation.sh: one markdown row per
pretrain artifact (its report, and the probes of its freeze on the other-seed dataset), and copy
its figures (time to quality, reconstructions) into an output folder.

    python experiments/representation_table.py --out docs/results/door --probe ID PRETRAIN_ID ...
        [--keep docs/results/door/table1/representation.md]

--keep: the rows of an earlier table whose encoder this call does not measure are kept (the
studies run over several machines, whose stores are gone).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from results_table import representation

from nerfrl.models.train import plot_quality
from nerfrl.names import method_label, other_width
from nerfrl.store import Store, resolve_root


def freeze_of(store: Store, pretrain_id: str, probe_id: str) -> dict:
    """probes.json of the newest freeze of `pretrain_id` that scored dataset `probe_id`."""
    found: list[tuple[str, Path]] = []
    for m in store.root.glob("freeze/*/manifest.json"):
        man = json.loads(m.read_text())
        if man["inputs"].get("pretrain") == pretrain_id and man["inputs"].get("probe") == probe_id:
            found.append((man["created"], m.parent / "probes.json"))
    return json.loads(max(found)[1].read_text()) if found else {}


def names(p: dict) -> tuple[str, str]:
    """A pretrain's row name as `compare` names its runs' method (the method, untrained, a
    convnet width other than 32) and the tag of its figures' file names."""
    width, untrained = other_width(p), p["epochs"] == 0
    name = (
        method_label(p["encoder"], p["decoder"])
        + (", untrained" if untrained else "")
        + (f", width {width}" if width else "")
    )
    tag = (
        ("field-" if p["encoder"] == "field" else "")
        + p["decoder"]
        + ("-untrained" if untrained else "")
        + (f"-width{width}" if width else "")
    )
    return name, tag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ids", nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--probe", required=True, help="the other-seed collect artifact id")
    ap.add_argument("--store", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="an earlier table to complete")
    args = ap.parse_args()
    store = Store(resolve_root(args.store))
    args.out.mkdir(parents=True, exist_ok=True)
    print(
        "| encoder | steps | train min (measured) | last epoch "
        "| loss-region PSNR (mean image; contrastive: held-out top-1) | gain "
        "| full PSNR (mean) | probes on another seed: mlp / knn / linear mean R^2 "
        "| per target (mlp) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    probe_id = store.get(args.probe).id
    new = [(a, *names(a.manifest["params"])) for a in map(store.get, args.ids)]
    kept = representation(args.keep) if args.keep is not None and args.keep.exists() else {}
    for name, cells in kept.items():
        if name not in {name for _, name, _ in new}:
            print("| " + " | ".join(cells) + " |")
    for a, name, tag in new:
        m = a.manifest["metrics"]
        f = freeze_of(store, a.id, probe_id)
        ran = json.loads((a.path / "checkpoints" / "index.json").read_text())["last"]
        targets = ", ".join(
            f"{k[len('other_mlp_') :]} {v:.2f}"
            for k, v in f.items()
            if k.startswith("other_mlp_") and not k.endswith("_mean")
        )
        psnr = (
            (
                f"{m['psnr_region']:.1f} ({m['mean_psnr_region']:.1f}) "
                f"| {m['psnr_region_gain']:+.1f} "
                f"| {m['psnr_full']:.1f} ({m['mean_psnr_full']:.1f})"
            )
            if "psnr_region" in m
            else f"top-1 {m['val_accuracy']:.2f} (chance {m['val_chance']:.2f}) | - | -"
            if "val_accuracy" in m
            else "- | - | -"
        )
        probes = " / ".join(
            f"{f.get(f'other_{k}_r2_mean', float('nan')):.2f}" for k in ("mlp", "knn", "linear")
        )
        print(
            f"| {name} | {m['steps']} | {m['train_minutes']:.1f} | {ran} | {psnr} "
            f"| {probes} | {targets} |"
        )
        if (a.path / "report.json").exists():
            rows = json.loads((a.path / "report.json").read_text())
            plot_quality(args.out / f"quality_{tag}.png", rows)
        grids = sorted((a.path / "grids").glob("*.png"))
        if grids:
            shutil.copy(grids[-1], args.out / f"recon_{tag}.png")


if __name__ == "__main__":
    main()
