from functools import partial
from pathlib import Path

import numpy as np
from PIL import Image
from stable_baselines3.common.vec_env import DummyVecEnv

from nerfrl.names import MASK_PERTURBATIONS
from nerfrl.rl.evaluate import (
    PERTURBATIONS,
    MaskPerturbation,
    Summary,
    remove_patches,
    run_episodes,
    views_frame,
    write_gif,
)
from nerfrl.rl.wrapper import EncoderFeatures, EncodingVecEnv, StateFeatures
from tests.rl.conftest import ProjectionEncoder, make_tiny


def test_every_mask_perturbation_level_has_its_patch_count() -> None:
    assert tuple(PERTURBATIONS) == MASK_PERTURBATIONS


def test_remove_patches_clears_exactly_the_asked_patches() -> None:
    masks = np.ones((2, 3, 2, 32, 32), dtype=bool)
    out, boxes = remove_patches(masks, 6, 4, np.random.default_rng(0))
    assert boxes.shape == (2, 3, 2, 6, 4)
    expected = masks.copy()
    for idx in np.ndindex(2, 3, 2):
        for r0, c0, r1, c1 in boxes[idx]:
            assert (r1 - r0, c1 - c0) == (4, 4) or r0 == 0 or c0 == 0 or r1 == 32 or c1 == 32
            expected[idx][r0:r1, c0:c1] = False
    np.testing.assert_array_equal(out, expected)  # removed == union of the 6 boxes, nothing else
    assert masks.all()  # input untouched
    assert len({tuple(b) for b in boxes[0, 0, 0]}) == 6  # six distinct patches on a full mask


def test_patches_land_on_the_object_and_none_removes_nothing() -> None:
    masks = np.zeros((1, 1, 2, 32, 32), dtype=bool)
    masks[0, 0, 0, 10:14, 20:24] = True  # a small object
    out, boxes = remove_patches(masks, 2, 8, np.random.default_rng(1))
    assert not out[0, 0, 0].any()  # an 8x8 patch centred on a 4x4 object removes all of it
    for r0, c0, r1, c1 in boxes[0, 0, 0]:
        assert r0 <= 13 and r1 > 10 and c0 <= 23 and c1 > 20
    same, _ = remove_patches(masks, 0, 8, np.random.default_rng(1))
    np.testing.assert_array_equal(same, masks)


def test_mask_perturbation_never_touches_images(encoder: ProjectionEncoder) -> None:
    feats = EncoderFeatures(encoder, mask_transform=MaskPerturbation(2, 0.25, seed=0))
    venv = EncodingVecEnv(
        DummyVecEnv([partial(make_tiny, ("images", "masks", "cameras"))] * 2), feats
    )
    venv.seed(0)
    venv.reset()
    raw = venv.last_raw
    seen = encoder.calls[-1]
    np.testing.assert_array_equal(seen["images"], raw["images"])
    assert (seen["masks"] <= raw["masks"]).all()  # only removes mask pixels
    assert seen["masks"].sum() < raw["masks"].sum()
    venv.close()


def test_episodes_depend_on_seed_not_on_worker_count() -> None:
    def act(obs: np.ndarray) -> np.ndarray:
        return np.clip(obs[:, 3:5] - obs[:, 0:2], -1, 1) * 4  # towards the goal (keypoints)

    res = []
    for n in (1, 3):
        venv = EncodingVecEnv(
            DummyVecEnv([partial(make_tiny, ("keypoints",))] * n), StateFeatures("keypoints", 6)
        )
        res.append(run_episodes(venv, act, 100, 5))
    assert res[0] == res[1] and [e.seed for e in res[0]] == [100, 101, 102, 103, 104]
    s = Summary.of(res[0])
    assert s.success_rate == 1.0 and s.ci_low < 1.0 == s.ci_high  # the greedy policy solves it
    assert all(e.length < 16 for e in res[0])


def test_views_frame_and_gif(tmp_path: Path) -> None:
    views = np.zeros((3, 8, 10, 3), np.uint8)
    views[1] = 255
    frame = views_frame(views)
    assert frame.shape == (8, 30, 3) and frame[:, 10:20].min() == 255 and frame[:, :10].max() == 0
    assert views_frame(views, views).shape == (16, 30, 3)
    gif = write_gif([frame, 255 - frame], tmp_path / "a.gif")
    assert Image.open(gif).n_frames == 2


def test_oracle_rollouts_on_push_count_as_successes() -> None:
    """The success flag of the real env reaches the episode records (scripted oracle policy)."""
    from nerfrl.rl.ppo import NerfrlEnvFn

    fn = NerfrlEnvFn("push", (("res", 32), ("views", 1)), ("state",))
    venv = EncodingVecEnv(DummyVecEnv([fn]), StateFeatures("state", 8))
    eps = run_episodes(venv, lambda obs: np.stack(venv.env_method("oracle_action")), 10**6, 2)
    assert [e.success for e in eps] == [True, True]
    assert all(e.ret >= 1.0 and e.length < 100 for e in eps)
    venv.close()
