import csv
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfrl import stages
from nerfrl.errors import ConfigError
from nerfrl.rl.policy import PolicyInfo
from nerfrl.rl.ppo import select_checkpoint
from nerfrl.rl.seeds import TEST_SEED_BASE
from nerfrl.stages import eval as ev
from nerfrl.stages import ppo, split_params
from nerfrl.store import artifact_id
from tests.rl.conftest import TinyEnv
from tests.stages.test_ppo import TINY, spy_envs, tiny_encoder_run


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


def test_eval_shapes_replace_the_policys(monkeypatch, tmp_path: Path) -> None:
    """A policy trained on test shapes, tested on train shapes with shapes=train and on every
    shape, as before the split, with the default all."""
    from nerfrl.envs import make
    from nerfrl.envs.door import DoorEnv

    kp = tmp_path / "kp"
    kp.mkdir()
    ppo.run(ppo.Config(env="door", state="keypoints", n_envs=1, shapes="test", **TINY), {}, kp)
    made, drawn = spy_envs(monkeypatch)
    out = tmp_path / "train"
    out.mkdir()
    m = ev.run(
        ev.Config(episodes=4, checkpoint="last", n_envs=1, shapes="train"), {"policy": kp}, out
    )
    assert m["shapes"] == json.loads((out / "eval.json").read_text())["shapes"] == "train"
    assert made and all(kw["shapes"] == "train" for kw in made)
    assert len(drawn) >= 4 and not any(DoorEnv.in_test_region(s) for s in drawn)
    made.clear()
    drawn.clear()
    out = tmp_path / "all"
    out.mkdir()
    assert ev.run(ev.Config(episodes=1, n_envs=1), {"policy": kp}, out)["shapes"] == "all"
    assert made and all(kw["shapes"] == "all" for kw in made)
    first = make("door", res=16, views=1)
    first.reset(seed=TEST_SEED_BASE)  # a shape outside the region: not the policy's split
    assert not DoorEnv.in_test_region(first.shape_params)
    np.testing.assert_array_equal(drawn[0], first.shape_params)
    first.close()


def test_eval_shapes_keep_ids_and_need_the_multi_shape_env(tmp_path: Path) -> None:
    stage = stages.load("eval")
    cfg = stage.resolve("cpu", None, []).cfg
    # the id of this config before `shapes` existed
    assert artifact_id("eval", stage.version, split_params(cfg)[0], {}) == (
        "aee0851ee43b7ce8bdf417690255a13fb7c0b95e612887bb29dee401a65809f7"
    )
    assert split_params(ev.Config(shapes="test"))[0]["shapes"] == "test"
    with pytest.raises(ConfigError, match="shapes = 'unseen' is invalid; valid: train, test, all"):
        ev.Config(shapes="unseen")
    kwargs = {"views": 4, "res": 64, "single_shape": True}
    PolicyInfo({"env": "door", "state": "random"}, "Random", None, 3, kwargs).write(tmp_path)
    ev.check(ev.Config(), {"policy": tmp_path})
    with pytest.raises(ConfigError, match="policy's env is the single-shape one"):
        ev.check(ev.Config(shapes="test"), {"policy": tmp_path})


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
