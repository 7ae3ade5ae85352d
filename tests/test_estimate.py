"""The expected duration of a plan: unit costs timed on this machine, nodes laid out on cores."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfrl.experiment import Experiment, expand
from nerfrl.experiment.estimate import Meter, Work, layout, work_of
from nerfrl.store import Store

TINY = {
    "name": "tiny-estimate",
    "preset": "tiny",
    "envs": ["door"],
    "methods": ["comp+image", "keypoints", "random"],
    "seeds": [0],
    "ppo": {"steps": 256, "eval_every": 128, "eval_episodes": 2, "n_steps": 64, "n_envs": 1},
}


def _plan(tmp_path: Path, steps: int = 256):
    raw = {**TINY, "ppo": {**TINY["ppo"], "steps": steps}}
    lines = [f'name = "{raw["name"]}"', 'preset = "tiny"', 'envs = ["door"]', "seeds = [0]"]
    lines.append("methods = [" + ", ".join(f'"{m}"' for m in raw["methods"]) + "]")
    lines += ["[ppo]", *(f"{k} = {v}" for k, v in raw["ppo"].items())]
    path = tmp_path / f"e{steps}.toml"
    path.write_text("\n".join(lines) + "\n")
    return expand(Experiment.load(path))


def test_a_node_is_one_core_seconds_split_over_the_cores_it_can_use() -> None:
    w = Work(serial=2.0, parallel=8.0, width=2)
    assert w.seconds(1) == 10.0 and w.seconds(2) == 6.0 and w.seconds(4) == 6.0


@pytest.mark.slow
def test_each_node_costs_what_it_repeats_and_ppo_grows_with_its_steps(tmp_path: Path) -> None:
    meter = Meter()
    short, long = _plan(tmp_path, 256), _plan(tmp_path, 512)
    works = {n.label: work_of(n, meter) for n in short.nodes}
    assert all(works[n.label].seconds(1) > 0 for n in short.nodes if n.stage != "compare")
    nerf, keypoints = works["door comp+image @best seed 0"], works["door keypoints seed 0"]
    assert nerf.parallel > keypoints.parallel  # rendering and an encoder forward every step
    doubled = {n.label: work_of(n, meter) for n in long.nodes}

    def more(label: str) -> float:  # what 256 more steps add
        return doubled[label].seconds(1) - works[label].seconds(1)

    assert more("door comp+image @best seed 0") > more("door keypoints seed 0") > 0
    assert doubled["door comp+image @best"].seconds(1) == works["door comp+image @best"].seconds(1)
    assert meter.spent > 0 and len(meter.cache) >= 5  # each unit timed once, then reused


def test_the_layout_runs_independent_nodes_side_by_side(tmp_path: Path) -> None:
    plan = _plan(tmp_path)
    (tmp_path / "store").mkdir()
    store = Store(tmp_path / "store")
    todo = plan.nodes
    works = {n.id: Work(parallel=10.0) for n in todo}
    serial = layout(todo, works, store, jobs=1, cores=2, pinned=False)
    assert serial == pytest.approx(10.0 * len(todo))
    side = layout(todo, works, store, jobs=2, cores=2, pinned=False)
    chain = 10.0 * 5  # collect -> pretrain -> freeze -> ppo -> compare
    assert chain <= side < serial
    wide = {n.id: Work(parallel=10.0, width=2) for n in todo}
    alone = layout(todo, wide, store, jobs=1, cores=2, pinned=False)
    pinned = layout(todo, wide, store, jobs=1, cores=2, pinned=True)
    assert alone == pytest.approx(5.0 * len(todo)) and pinned == pytest.approx(serial)


def test_a_finished_run_prices_the_other_seeds_and_budgets_of_its_row(tmp_path: Path) -> None:
    """Its wall time per step, not a timing of random actions: what a run costs follows what
    its policy learns to do."""
    import json

    from nerfrl.stages import split_params

    (tmp_path / "store").mkdir()
    store = Store(tmp_path / "store")
    short, long = _plan(tmp_path, 256), _plan(tmp_path, 512)

    def keypoints(plan):  # noqa: ANN001, ANN202
        return next(n for n in plan.nodes if n.stage == "ppo" and n.method == "keypoints")

    done = keypoints(short)
    (d := store.path("ppo", done.id)).mkdir(parents=True)
    manifest = {"params": split_params(done.cfg)[0], "inputs": {}, "wall_time_s": 64.0}
    (d / "manifest.json").write_text(json.dumps({**manifest, "metrics": {"steps": 256}}))
    meter = Meter(store=store)
    assert work_of(keypoints(long), meter) == Work(serial=128.0)  # 0.25 s a step, 512 steps
    nerf = next(n for n in long.nodes if n.stage == "ppo" and n.method == "comp+image")
    assert meter.past(nerf) is None and meter.priced == 1  # no finished run of its row


def test_a_resumed_run_prices_by_its_last_attempt_and_a_resume_point_by_what_is_left(
    tmp_path: Path,
) -> None:
    import json

    from rich.console import Console

    from nerfrl.experiment import plan_table
    from nerfrl.stages import split_params
    from nerfrl.store import RESUME_STATUS

    (tmp_path / "store").mkdir()
    store = Store(tmp_path / "store")
    short, long = _plan(tmp_path, 256), _plan(tmp_path, 512)
    done, todo = (next(n for n in p.nodes if n.method == "keypoints") for p in (short, long))
    (d := store.path("ppo", done.id)).mkdir(parents=True)
    manifest = {"params": split_params(done.cfg)[0], "inputs": {}, "wall_time_s": 32.0}
    metrics = {"steps": 256, "resumed_from": 128}  # its last attempt ran 128 steps in 32 s
    (d / "manifest.json").write_text(json.dumps({**manifest, "metrics": metrics}))
    (work := store.tmp / f"{todo.id}-resume").mkdir(parents=True)
    (work / RESUME_STATUS).write_text(json.dumps({"step": 384, "of": 512}))
    assert store.resume_status(todo.id) == {"step": 384, "of": 512}
    assert work_of(todo, Meter(store=store)) == Work(serial=32.0)  # 0.25 s a step, 128 left
    console = Console(width=200, record=True)
    console.print(plan_table(long, store))
    assert "resumes at 384" in console.export_text()  # the plan says so before it runs
