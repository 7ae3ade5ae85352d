"""`nerfrl board`: TensorBoard over the event files of ppo runs, each named after its run.

A ppo run writes its event files into `tensorboard/` of its work folder while it trains and
keeps them in its artifact, so the board shows finished runs and the runs still training
(`.tmp/<id>-*/` of a live builder). Names and folders come from ppo.json, read as plain JSON so
that the command starts without importing torch.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from nerfrl.store import Store, StoreError

EVENTS = "tensorboard"
"""== nerfrl.rl.ppo.TENSORBOARD (a test holds them equal; importing it would import torch)."""
POLICY = "ppo.json"
"""== nerfrl.rl.policy.PolicyInfo.FILE."""


def run_name(run_dir: Path, id: str) -> str:
    """`<env> <method> seed <s> <id8>` from the run's ppo.json, without the ',' and ':' that
    separate entries of TensorBoard's --logdir_spec."""
    info = json.loads((run_dir / POLICY).read_text())
    name = f"{info['config']['env']} {info['method']} seed {info['config']['seed']} {id[:8]}"
    return re.sub(r"[,:]", " ", name)


def live_runs(store: Store) -> dict[str, Path]:
    """id -> work folder of each ppo run still training (its builder alive, ppo.json written)."""
    if not store.tmp.is_dir():
        return {}
    dead = set(store.leftovers())
    return {
        d.name.split("-")[0]: d
        for d in sorted(store.tmp.iterdir())
        if d not in dead and (d / POLICY).is_file() and (d / EVENTS).is_dir()
    }


def runs(store: Store, refs: list[str]) -> dict[str, Path]:
    """Run name -> event folder: of the ppo artifacts `refs` names, or of every ppo artifact
    and every ppo run in progress; finished runs that predate event files are left out."""
    if refs:
        found = [store.get(r) for r in refs]
        bad = [a for a in found if a.stage != "ppo"]
        if bad:
            raise StoreError(f"{bad[0].short} is a {bad[0].stage} artifact; board shows ppo runs")
        missing = [a for a in found if not (a.path / EVENTS).is_dir()]
        if missing:
            raise StoreError(
                f"ppo {missing[0].short} has no TensorBoard event files (it was built before "
                "ppo wrote them); rebuild it, or leave it out"
            )
        dirs = {a.id: a.path for a in found}
    else:
        dirs = {a.id: a.path for a in store.artifacts("ppo") if (a.path / EVENTS).is_dir()}
        dirs |= live_runs(store)
    if not dirs:
        raise StoreError(
            f"no ppo runs with TensorBoard event files in {store.root}: run `nerfrl ppo`"
        )
    return {run_name(d, id): d / EVENTS for id, d in dirs.items()}


def command(named: dict[str, Path], port: int) -> list[str]:
    """The `tensorboard` command line showing every named event folder."""
    commas = [p for p in named.values() if "," in str(p)]
    if commas:
        raise StoreError(f"{commas[0]} has a ',', which TensorBoard's --logdir_spec cannot hold")
    spec = ",".join(f"{name}:{path}" for name, path in sorted(named.items()))
    return ["tensorboard", "--logdir_spec", spec, "--port", str(port)]
