import csv
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfrl.rl.evaluate import TEST_SEED_BASE
from nerfrl.rl.ppo import select_checkpoint
from nerfrl.stages import eval as ev
from nerfrl.stages import ppo
from tests.rl.conftest import TinyEnv
from tests.stages.test_ppo import TINY, tiny_encoder_run


def test_eval_with_high_mask_perturbation_and_video(monkeypatch, tmp_path: Path) -> None:
    ppo_dir, _, enc = tiny_encoder_run(monkeypatch, tmp_path)
    enc.calls.clear()
    out = tmp_path / "eval"
    out.mkdir()
    cfg = ev.Config(episodes=2, checkpoint="best", mask_perturb="high", video=1, n_envs=1)
    m = ev.run(cfg, {"policy": ppo_dir, "policy.encoder": tmp_path / "frozen"}, out)
    assert m["episodes"] == 2 and m["mask_perturb"] == "high"
    assert m["checkpoint_step"] in (64, 128) and m["ci_low"] <= m["success_rate"] <= m["ci_high"]
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [int(r["seed"]) for r in rows] == [TEST_SEED_BASE, TEST_SEED_BASE + 1]
    assert json.loads((out / "eval.json").read_text())["success_rate"] == m["success_rate"]
    gif = Image.open(out / "videos" / "episode_000.gif")
    assert gif.size == (2 * 16, 2 * 16)  # views, and below them the views cut to the masks
    total_ms = 0
    for k in range(gif.n_frames):  # PIL merges identical frames, so count time, not frames
        gif.seek(k)
        total_ms += gif.info["duration"]
    assert total_ms == 100 * int(rows[0]["length"])  # one 10 fps frame per step
    # the encoder saw the env's own images and perturbed (strictly smaller) masks
    first, _ = TinyEnv().reset(seed=TEST_SEED_BASE)
    seen = enc.calls[0]
    np.testing.assert_array_equal(seen["images"][0], first["images"])
    assert (seen["masks"][0] <= first["masks"]).all()
    assert seen["masks"][0].sum() < first["masks"].sum()


def test_checkpoint_selection(tmp_path: Path) -> None:
    (tmp_path / "checkpoints.json").write_text(
        json.dumps(
            [
                {"step": 50, "path": "a.zip", "success_rate": 0.5},
                {"step": 100, "path": "b.zip", "success_rate": 0.7},
                {"step": 150, "path": "c.zip", "success_rate": 0.1},
            ]
        )
    )
    assert select_checkpoint(tmp_path, "best") == (100, tmp_path / "checkpoints" / "b.zip")
    assert select_checkpoint(tmp_path, "last")[0] == 150
    assert select_checkpoint(tmp_path, "50")[0] == 50
    with pytest.raises(ValueError, match="no checkpoint at step 75"):
        select_checkpoint(tmp_path, "75")


def test_state_policy_cannot_take_mask_perturbation(tmp_path: Path) -> None:
    kp = tmp_path / "kp"
    kp.mkdir()
    ppo.run(ppo.Config(env="push", state="keypoints", n_envs=1, **TINY), {}, kp)
    out = tmp_path / "eval"
    out.mkdir()
    with pytest.raises(ValueError, match="need an encoder"):
        ev.check(ev.Config(mask_perturb="low"), {"policy": kp})
    m = ev.run(ev.Config(episodes=2, checkpoint="last", n_envs=1), {"policy": kp}, out)
    assert m["method"] == "Keypoints" and m["checkpoint_step"] == 128 and m["episodes"] == 2


def test_mask_table_reads_each_encoder_run_of_one_env_and_budget(tmp_path: Path) -> None:
    """The study's table scans the store: encoder runs of the env and step budget only, each
    with its newest best-checkpoint eval of 30 episodes per level; --queue skips state policies."""
    from experiments.mask_table import encoder_runs, evals_of, queue

    from nerfrl.store import Store

    def put(stage: str, id: str, created: str, **manifest: object) -> None:
        d = tmp_path / stage / id
        d.mkdir(parents=True)
        (d / "manifest.json").write_text(json.dumps({"created": created, **manifest}))

    put("ppo", "a" * 64, "1", env="door", params={"steps": 100}, inputs={"encoder": "e"})
    put("ppo", "b" * 64, "2", env="door", params={"steps": 100}, inputs={})  # keypoints
    put("ppo", "c" * 64, "3", env="mug", params={"steps": 100}, inputs={"encoder": "e"})
    put("ppo", "d" * 64, "4", env="door", params={"steps": 50}, inputs={"encoder": "e"})
    for i, (level, created, rate, n) in enumerate(
        [
            ("low", "5", 0.1, 30),
            ("low", "7", 0.4, 30),
            ("none", "6", 0.9, 30),
            ("none", "8", 0.5, 100),
        ]
    ):
        put(
            "eval",
            f"{i}" * 64,
            created,
            inputs={"policy": "a" * 64},
            params={"checkpoint": "best", "mask_perturb": level, "episodes": n},
        )
        (tmp_path / "eval" / (f"{i}" * 64) / "eval.json").write_text(
            json.dumps({"success_rate": rate})
        )
    store = Store(tmp_path)
    assert [a.id for a in encoder_runs(store, "door", 100)] == ["a" * 64]
    evals = evals_of(store, "a" * 64)
    assert {k: v["success_rate"] for k, v in evals.items()} == {"low": 0.4, "none": 0.9}
    assert evals_of(store, "a" * 64, episodes=100)["none"]["success_rate"] == 0.5  # a recheck
    lines = queue(store, ["a" * 64, "b" * 64])
    assert lines == [
        f"--policy {'a' * 64} --checkpoint best --mask-perturb {lv}"
        for lv in ("none", "low", "high")
    ]


def test_mask_table_keeps_the_earlier_seeds_it_does_not_measure() -> None:
    """The study runs over machines whose stores are gone: an earlier seed stays unless this
    store measures it again, which replaces it; a row whose seeds are all earlier is kept as
    written, a merged row's means are over its seeds."""
    from experiments.mask_table import merge, parse, render

    earlier = "\n".join(
        [
            "| method | seeds | none perturbation | low perturbation | high perturbation |",
            "| --- | --- | --- | --- | --- |",
            "| A | 0 1 | 0.02 (0.00, 0.03) | 0.50 (0.40, 0.60) | – |",
            "| B | 0 1 | 1.00 (1.00, 1.00) | 0.05 (0.00, 0.10) | 0.20 (–, 0.20) |",
        ]
    )
    rows = parse(earlier)
    assert rows["A"] == {0: {"none": 0.0, "low": 0.4}, 1: {"none": 0.03, "low": 0.6}}
    assert rows["B"][0] == {"none": 1.0, "low": 0.0}
    new = {
        "B": {1: {"none": 0.5, "low": 0.5, "high": 0.5}, 2: {"none": 0.9}},
        "C": {2: {"none": 0.1, "low": 0.2, "high": 0.3}},
    }
    lines = render(merge(new, rows), earlier)
    assert lines[2] == earlier.splitlines()[2]  # A untouched: its 0.02 is not recomputed
    assert lines[3] == (
        "| B | 0 1 2 | 0.80 (1.00, 0.50, 0.90) | 0.25 (0.00, 0.50, –) | 0.50 (–, 0.50, –) |"
    )
    assert lines[4] == "| C | 2 | 0.10 (0.10) | 0.20 (0.20) | 0.30 (0.30) |"
    assert parse("\n".join(lines))["B"][2] == {"none": 0.9}  # what it writes, it reads back
