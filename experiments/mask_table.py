"""The mask-perturbation table (the paper's appendix): for each method, the test success of its
policies evaluated at their best checkpoint without, with low (2) and with high (6 patches per
object and view) mask perturbation, from the `eval` artifacts of the store's encoder ppo runs of
one env and step budget; `--queue` prints the `nerfrl eval` arguments that measure given runs.

    python experiments/mask_table.py --queue PPO_ID ... > queue   # then: nerfrl eval LINE
    python experiments/mask_table.py --env door --steps 61440 [--keep .../mask-perturbation.md]

--keep: the seeds of an earlier table that this store does not measure are kept, per method (the
studies run over several machines, whose stores are gone); a seed measured again is replaced.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nerfrl.models.records import EncoderInfo
from nerfrl.rl.policy import PolicyInfo
from nerfrl.stages.compare import label
from nerfrl.stages.eval import Config as EvalConfig
from nerfrl.store import Artifact, Store, resolve_root

LEVELS = ("none", "low", "high")
EPISODES = EvalConfig().episodes  # what --queue's evals run (the paper's 30)


def evals_of(store: Store, ppo_id: str, episodes: int = EPISODES) -> dict[str, dict]:
    """eval.json of the newest eval of the run at each perturbation level (best checkpoint) over
    `episodes` test rollouts, so that a longer recheck of one row does not enter the table."""
    found: dict[str, tuple[str, dict]] = {}
    for m in store.root.glob("eval/*/manifest.json"):
        man = json.loads(m.read_text())
        p = man["params"]
        if (
            man["inputs"].get("policy") != ppo_id
            or p.get("checkpoint") != "best"
            or p.get("episodes") != episodes
        ):
            continue
        level = p["mask_perturb"]
        if level not in found or man["created"] > found[level][0]:
            found[level] = (man["created"], json.loads((m.parent / "eval.json").read_text()))
    return {level: result for level, (_, result) in found.items()}


def encoder_runs(store: Store, env: str, steps: int) -> list[Artifact]:
    """The store's ppo runs of `env` with `steps` whose policy reads a frozen encoder, oldest
    first."""
    runs = [
        a
        for a in store.artifacts("ppo")
        if a.manifest.get("env") == env
        and a.manifest["params"].get("steps") == steps
        and "encoder" in a.manifest["inputs"]
    ]
    return sorted(runs, key=lambda a: a.manifest["created"])


def queue(store: Store, ids: list[str]) -> list[str]:
    """`nerfrl eval` arguments measuring each encoder run of `ids` at every level (state
    policies see no masks)."""
    runs = [a for a in map(store.get, ids) if "encoder" in a.manifest["inputs"]]
    return [f"--policy {a.id} --checkpoint best --mask-perturb {lv}" for a in runs for lv in LEVELS]


Seeds = dict[int, dict[str, float]]  # seed -> level -> success rate


def written(table: str) -> dict[str, str]:
    """Method -> its row's line, of a table this script wrote."""
    return {line.split("|")[1].strip(): line for line in table.splitlines()[2:]}


def parse(table: str) -> dict[str, Seeds]:
    """Method -> seed -> level -> success of a table this script wrote (its cells list each
    seed's value in the order of the seeds column, – where a level was not measured)."""
    rows: dict[str, Seeds] = {}
    for name, line in written(table).items():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        seeds = [int(x) for x in cells[1].split()]
        rows[name] = {seed: {} for seed in seeds}
        for level, cell in zip(LEVELS, cells[2:], strict=True):
            if cell == "–":
                continue
            values = cell[cell.index("(") + 1 : cell.index(")")].split(", ")
            if len(values) != len(seeds):
                raise ValueError(f"{name}: {len(values)} values at {level} for seeds {seeds}")
            for seed, v in zip(seeds, values, strict=True):
                if v != "–":
                    rows[name][seed][level] = float(v)
    return rows


def merge(new: dict[str, Seeds], earlier: dict[str, Seeds]) -> dict[str, Seeds]:
    """Earlier's methods and seeds, each seed that `new` measures replaced, then new methods."""
    merged = {name: dict(seeds) for name, seeds in earlier.items()}
    for name, seeds in new.items():
        merged.setdefault(name, {}).update(seeds)
    return merged


def render(rows: dict[str, Seeds], earlier: str = "") -> list[str]:
    """The table's lines: per level the mean over the seeds measured there, then each seed's;
    a row of `earlier` whose seeds are all unchanged is kept as written (its mean came from
    unrounded values)."""
    before = parse(earlier)
    kept = {name: line for name, line in written(earlier).items() if before[name] == rows.get(name)}
    lines = [
        "| method | seeds | " + " | ".join(f"{lv} perturbation" for lv in LEVELS) + " |",
        "| --- | --- |" + " --- |" * len(LEVELS),
    ]
    for name, by_seed in rows.items():
        if name in kept:
            lines.append(kept[name])
            continue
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
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ids", nargs="*", help="with --queue: ppo artifact ids")
    ap.add_argument("--queue", action="store_true", help="print eval arguments for ids")
    ap.add_argument("--env")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--store", default=None)
    ap.add_argument("--keep", type=Path, default=None, help="an earlier table to complete")
    ap.add_argument("--episodes", type=int, default=EPISODES, help="the evals' test rollouts")
    args = ap.parse_args()
    store = Store(resolve_root(args.store))
    if args.queue:
        print("\n".join(queue(store, args.ids)))
        return
    if args.env is None or args.steps is None:
        ap.error("the table needs --env and --steps")
    new: dict[str, Seeds] = {}
    for run in encoder_runs(store, args.env, args.steps):
        encoder = run.manifest["inputs"]["encoder"]
        info = PolicyInfo.read(run.path)
        name = label(info, EncoderInfo.read(store.get(encoder).path))
        evals = evals_of(store, run.id, args.episodes)
        if evals:  # runs without an eval yet are left out, not shown as gaps
            seed = int(info.config["seed"])
            new.setdefault(name, {})[seed] = {lv: r["success_rate"] for lv, r in evals.items()}
    earlier = args.keep.read_text() if args.keep is not None and args.keep.exists() else ""
    print("\n".join(render(merge(new, parse(earlier)), earlier)))


if __name__ == "__main__":
    main()
