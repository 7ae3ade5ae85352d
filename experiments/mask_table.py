"""The mask-perturbation table (the paper's appendix): for each method, the test success of its
policies evaluated at their best checkpoint without, with low (2) and with high (6 patches per
object and view) mask perturbation, from the `eval` artifacts of the store's encoder ppo runs of
one env and step budget; `--queue` prints the `nerfrl eval` arguments that measure given runs.

    python experiments/mask_table.py --queue PPO_ID ... > queue   # then: nerfrl eval LINE
    python experiments/mask_table.py --env door --steps 61440 [--keep .../mask-perturbation.md]

--keep: the rows of an earlier table whose method this store does not measure are kept (the
studies run over several machines, whose stores are gone).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nerfrl.models.records import EncoderInfo
from nerfrl.rl.policy import PolicyInfo
from nerfrl.stages.compare import label
from nerfrl.store import Artifact, Store, resolve_root

LEVELS = ("none", "low", "high")


def evals_of(store: Store, ppo_id: str) -> dict[str, dict]:
    """eval.json of the newest eval of the run at each perturbation level (best checkpoint)."""
    found: dict[str, tuple[str, dict]] = {}
    for m in store.root.glob("eval/*/manifest.json"):
        man = json.loads(m.read_text())
        if man["inputs"].get("policy") != ppo_id or man["params"].get("checkpoint") != "best":
            continue
        level = man["params"]["mask_perturb"]
        if level not in found or man["created"] > found[level][0]:
            found[level] = (man["created"], json.loads((m.parent / "eval.json").read_text()))
    return {level: result for level, (_, result) in found.items()}


def encoder_runs(store: Store, env: str, steps: int) -> list[Artifact]:
    """The store's ppo runs of `env` with `steps` whose policy reads a frozen encoder, oldest
    first."""
    runs = [a for a in store.artifacts("ppo") if a.manifest.get("env") == env
            and a.manifest["params"].get("steps") == steps and "encoder" in a.manifest["inputs"]]
    return sorted(runs, key=lambda a: a.manifest["created"])


def queue(store: Store, ids: list[str]) -> list[str]:
    """`nerfrl eval` arguments measuring each encoder run of `ids` at every level (state
    policies see no masks)."""
    runs = [a for a in map(store.get, ids) if "encoder" in a.manifest["inputs"]]
    return [f"--policy {a.id} --checkpoint best --mask-perturb {lv}" for a in runs for lv in LEVELS]


def merge(new: dict[str, str], earlier: str) -> list[str]:
    """The rows of the earlier table whose method is not in `new` (method -> row), then new's."""
    kept = [row for row in earlier.splitlines()[2:] if row.split("|")[1].strip() not in new]
    return kept + list(new.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ids", nargs="*", help="with --queue: ppo artifact ids")
    ap.add_argument("--queue", action="store_true", help="print eval arguments for ids")
    ap.add_argument("--env")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--store", default=None)
    ap.add_argument("--keep", type=Path, default=None, help="an earlier table to complete")
    args = ap.parse_args()
    store = Store(resolve_root(args.store))
    if args.queue:
        print("\n".join(queue(store, args.ids)))
        return
    if args.env is None or args.steps is None:
        ap.error("the table needs --env and --steps")
    rows: dict[str, list[tuple[int, dict[str, dict]]]] = {}
    for run in encoder_runs(store, args.env, args.steps):
        encoder = run.manifest["inputs"]["encoder"]
        info = PolicyInfo.read(run.path)
        name = label(info, EncoderInfo.read(store.get(encoder).path))
        evals = evals_of(store, run.id)
        if evals:  # runs without an eval yet are left out, not shown as gaps
            rows.setdefault(name, []).append((int(info.config["seed"]), evals))
    new: dict[str, str] = {}
    for name, runs in rows.items():
        cells = []
        for level in LEVELS:
            values = [r[level]["success_rate"] for _, r in runs if level in r]
            cells.append("–" if not values else f"{sum(values) / len(values):.2f} ("
                         + ", ".join(f"{v:.2f}" for v in values) + ")")  # fmt: skip
        seeds = " ".join(str(seed) for seed, _ in runs)
        new[name] = f"| {name} | {seeds} | " + " | ".join(cells) + " |"
    earlier = args.keep.read_text() if args.keep is not None and args.keep.exists() else ""
    print("| method | seeds | " + " | ".join(f"{lv} perturbation" for lv in LEVELS) + " |")
    print("| --- | --- |" + " --- |" * len(LEVELS))
    print("\n".join(merge(new, earlier)))


if __name__ == "__main__":
    main()
