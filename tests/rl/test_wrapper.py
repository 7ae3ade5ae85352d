from functools import partial

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from nerfrl.rl.ppo import make_vec_env
from nerfrl.rl.wrapper import EncoderFeatures, EncodingVecEnv, StateFeatures
from tests.rl.conftest import ProjectionEncoder, make_tiny

KEYS = ("images", "masks", "cameras")


def _alone(encoder: ProjectionEncoder, raw: dict, i: int) -> np.ndarray:
    return encoder.encode(
        raw["images"][i : i + 1], raw["masks"][i : i + 1], raw["cameras"][i : i + 1]
    )[0]


def test_batched_encoding_equals_each_env_alone(encoder: ProjectionEncoder) -> None:
    venv = EncodingVecEnv(DummyVecEnv([partial(make_tiny, KEYS)] * 3), EncoderFeatures(encoder))
    venv.seed(5)
    z = venv.reset()
    assert z.shape == (3, encoder.dim) and z.dtype == np.float32
    assert len(encoder.calls) == 1 and encoder.calls[0]["images"].shape[0] == 3  # one forward pass
    raw = venv.last_raw
    for i in range(3):
        np.testing.assert_allclose(z[i], _alone(encoder, raw, i), rtol=1e-6, atol=1e-7)
    assert np.abs(z[0] - z[1]).max() > 1e-3  # different scenes give different latents
    rng = np.random.default_rng(0)
    saw_terminal = False
    for _ in range(40):
        z, _, dones, infos = venv.step(rng.uniform(-1, 1, (3, 2)).astype(np.float32))
        for i in range(3):
            np.testing.assert_allclose(
                z[i], _alone(encoder, venv.last_raw, i), rtol=1e-6, atol=1e-7
            )
            if dones[i]:
                saw_terminal = True
                term = infos[i]["terminal_observation"]
                assert term.shape == (encoder.dim,) and term.dtype == np.float32
    assert saw_terminal
    venv.close()


def test_subprocess_workers_match_in_process(encoder: ProjectionEncoder) -> None:
    fn = partial(make_tiny, KEYS)
    feats = EncoderFeatures(encoder)
    a, b = EncodingVecEnv(make_vec_env(fn, 2), feats), EncodingVecEnv(DummyVecEnv([fn] * 2), feats)
    a.seed(3)
    b.seed(3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    act = np.array([[0.5, -0.5], [-1.0, 1.0]], np.float32)
    for _ in range(5):
        za, ra, _, _ = a.step(act)
        zb, rb, _, _ = b.step(act)
        np.testing.assert_array_equal(za, zb)
        np.testing.assert_array_equal(ra, rb)
    a.close()
    b.close()


def test_state_features_flatten_keypoints_and_normalisation(encoder: ProjectionEncoder) -> None:
    venv = EncodingVecEnv(
        DummyVecEnv([partial(make_tiny, ("keypoints",))] * 2), StateFeatures("keypoints", 6)
    )
    venv.seed(1)
    x = venv.reset()
    assert x.shape == (2, 6)
    np.testing.assert_array_equal(x, venv.last_raw["keypoints"].reshape(2, 6))
    obs = {
        "images": np.full((1, 2, 16, 16, 3), 200, np.uint8),
        "masks": np.ones((1, 2, 2, 16, 16), bool),
        "cameras": np.zeros((1, 2, 3, 4), np.float32),
    }
    raw = EncoderFeatures(encoder)(obs)
    mean, std = np.full(encoder.dim, 0.5, np.float32), np.full(encoder.dim, 2.0, np.float32)
    np.testing.assert_allclose(
        EncoderFeatures(encoder, mean, std)(obs), (raw - 0.5) / 2.0, rtol=1e-6
    )


def test_encoding_in_the_workers_gives_the_reference_forwards_latents() -> None:
    """The fast path (each worker renders and encodes its own observation on one thread) sees
    the same observations and gives the latents of the batched forward in this process."""
    import torch

    from nerfrl.models import build_encoder
    from nerfrl.models.frozen import FrozenEncoder
    from nerfrl.rl.ppo import featurized_vec_env
    from tests.rl.conftest import OBJECTS, RES, V

    torch.manual_seed(0)
    net = build_encoder(
        "image",
        {
            "objects": 2,
            "res": [RES, RES],
            "latent": 8,
            "cnn": "convnet",
            "pool": "flatten",
            "enc_res": 0,
            "norm": "group",
        },
    )
    spec = {"env": "tiny", "objects": list(OBJECTS), "views": V, "res": [RES, RES]}
    feats = EncoderFeatures(
        FrozenEncoder(net, spec),
        mean=np.full(16, 0.1, np.float32),
        std=np.full(16, 2.0, np.float32),
    )
    assert (
        feats.in_workers
        and not EncoderFeatures(feats.encoder, mask_transform=np.logical_not).in_workers
    )
    fn = partial(make_tiny, KEYS + ("keypoints",))
    fast = featurized_vec_env(fn, feats, 2)
    ref = EncodingVecEnv(make_vec_env(fn, 2), EncoderFeatures(feats.encoder, feats.mean, feats.std))
    assert not isinstance(fast, EncodingVecEnv)
    for venv in (fast, ref):
        venv.seed(3)
    np.testing.assert_allclose(fast.reset(), ref.reset(), rtol=1e-5, atol=1e-6)
    rng = np.random.default_rng(1)
    for _ in range(20):
        act = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        (za, ra, da, ia), (zb, rb, db, ib) = fast.step(act), ref.step(act)
        np.testing.assert_allclose(za, zb, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for i in np.flatnonzero(da):
            np.testing.assert_allclose(
                ia[i]["terminal_observation"], ib[i]["terminal_observation"], rtol=1e-5, atol=1e-6
            )
    assert np.abs(za).max() > 1e-3
    fast.close()
    ref.close()
