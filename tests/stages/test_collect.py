"""collect: schema of data.zarr, determinism across worker counts, validation."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from nerfrl import stages
from nerfrl.envs import offline
from nerfrl.stages import collect, split_params
from nerfrl.stages.collect import Config
from nerfrl.store import artifact_id


def _arrays(path: Path) -> dict[str, np.ndarray]:
    g = zarr.open_group(str(path / "data.zarr"), mode="r")
    return {k: g[k][:] for k in g.array_keys()}


def test_workers_do_not_change_the_bytes(tmp_path: Path) -> None:
    n = collect.SHARD + 6  # two shards
    metrics = {}
    for w in (1, 2):
        metrics[w] = collect.run(
            Config(env="push", n=n, res=16, workers=w, seed=3), {}, tmp_path / str(w)
        )
    a, b = _arrays(tmp_path / "1"), _arrays(tmp_path / "2")
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype
        np.testing.assert_array_equal(a[k], b[k])
    assert metrics[1]["n"] == n and metrics[1]["shards"] == 2
    assert metrics[1]["episodes"] == metrics[2]["episodes"] == len(np.unique(a["episode"]))
    assert metrics[1]["obs_per_s"] > 0
    assert metrics[1]["shapes"] == len(np.unique(a["shape_params"], axis=0))
    # push restarts with a new box often, so a dataset holds many box configurations
    assert a["step"].max() < offline.PUSH_EPISODE <= 25
    assert metrics[1]["episodes"] >= n // offline.PUSH_EPISODE
    # trajectories: steps count up within an episode, episodes are numbered in order
    e, s = a["episode"], a["step"]
    assert e[0] == 0 and np.all(np.diff(e) >= 0) and np.all(np.diff(e) <= 1)
    assert np.all(s[1:][np.diff(e) == 0] == s[:-1][np.diff(e) == 0] + 1)
    assert np.all(s[1:][np.diff(e) == 1] == 0)
    other = collect.run(Config(env="push", n=8, res=16, workers=1, seed=4), {}, tmp_path / "4")
    assert other["n"] == 8
    assert not np.array_equal(_arrays(tmp_path / "4")["state"], a["state"][:8])


@pytest.mark.parametrize("env", ["mug", "door"])
def test_schema(tmp_path: Path, env: str) -> None:
    cfg = Config(env=env, n=5, views=2, res=24, workers=1, perturbed_views=True)
    metrics = collect.run(cfg, {}, tmp_path)
    json.dumps(metrics)
    g = zarr.open_group(str(tmp_path / "data.zarr"), mode="r")
    m, k, s, p = {"mug": (2, 4, 3, 8), "door": (2, 5, 4, 5)}[env]
    expect = {
        "images": ((5, 2, 24, 24, 3), np.uint8),
        "masks": ((5, 2, m, 24, 24), np.bool_),
        "cameras": ((5, 2, 3, 4), np.float32),
        "keypoints": ((5, k, 3), np.float32),
        "state": ((5, s), np.float32),
        "shape_params": ((5, p), np.float32),
        "episode": ((5,), np.int64),
        "step": ((5,), np.int64),
        "perturbed_images": ((5, 2, 24, 24, 3), np.uint8),
        "perturbed_masks": ((5, 2, m, 24, 24), np.bool_),
        "perturbed_cameras": ((5, 2, 3, 4), np.float32),
    }
    assert sorted(g.array_keys()) == sorted(expect)
    for name, (shape, dtype) in expect.items():
        assert g[name].shape == shape and g[name].dtype == dtype, name
        assert g[name].chunks[0] == collect.CHUNK and g[name].compressors
    attrs = dict(g.attrs)
    assert attrs["env"] == env and attrs["views"] == 2 and attrs["res"] == [24, 24]
    assert attrs["objects"] == list({"mug": ("mug", "hook"), "door": ("door", "pusher")}[env])
    assert attrs["camera_names"] == ["view0", "view1"] and "row 0 is the top" in attrs["convention"]
    assert attrs["n"] == 5 and attrs["seed"] == 0 and attrs["perturbed_views"] is True
    assert attrs["single_shape"] is False and np.array(attrs["workspace"]).shape == (2, 3)
    assert "shapes" not in attrs  # an `all` dataset's attrs are those of before the split
    masks = g["masks"][:]
    assert np.all(masks.any(axis=(1, 3, 4)).mean(0) >= 0.8)  # objects seen in some view
    assert not np.allclose(g["cameras"][:], g["perturbed_cameras"][:])
    assert len(np.unique(g["shape_params"][:], axis=0)) > 1  # new shapes per configuration
    if env == "mug":  # independent configurations, each its own "episode"
        np.testing.assert_array_equal(g["episode"][:], np.arange(5))
        np.testing.assert_array_equal(g["state"][:], g["keypoints"][:, 0])


def test_mug_samples_are_collision_free() -> None:
    from nerfrl.envs import make

    env = make("mug", res=16, views=1)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in offline.mug_samples(env, rng, 5):
        assert env.penetration(env.mug_geoms) <= 1e-4


def test_validation_and_presets() -> None:
    with pytest.raises(ValueError, match="mug, push, door"):
        Config(env="cartpole")
    with pytest.raises(ValueError, match="n = 0 is invalid; valid: > 0"):
        Config(n=0)
    assert {f.name for f in dataclasses.fields(Config)} >= {"env", "n", "workers", "seed"}
    # a square is an int (so the ids of square datasets did not change); else (height, width)
    assert Config(res=(64, 64)).res == 64 and Config(res=[150, 200]).res == (150, 200)
    assert Config(res=(150, 200)).size == (150, 200) and Config(res=48).size == (48, 48)
    with pytest.raises(ValueError, match=r"res = \(0, 20\) is invalid; valid: > 0"):
        Config(res=(0, 20))
    assert collect.INPUTS == {}  # collect starts every chain
    for preset in collect.PRESETS.values():
        assert sorted(preset) == sorted(collect.ENV_NAMES)
        for env, overrides in preset.items():
            Config(env=env, **overrides)


def test_shapes_all_keeps_the_ids_of_before_the_split() -> None:
    """The literals are the ids of these datasets before `shapes` existed; a split is a new id."""
    stage = stages.load("collect")

    def id_of(preset: str, env: str, **flags: object) -> str:
        cfg = stage.resolve(preset, env, [("flag", {"env": env, **flags})]).cfg
        return artifact_id("collect", stage.version, split_params(cfg)[0], {})

    assert id_of("tiny", "door") == (
        "819fcdc1cde414e5bb61648dc3c9d264dcc904dabf01ef1141815d090874f1ab"
    )
    assert id_of("cpu", "mug", shapes="all") == (
        "476e9b53a1d990551dbbf5cf73c492e6146a517ce605ddb07fa46ddbc04ca843"
    )
    splits = {id_of("tiny", "door", shapes=s) for s in ("train", "test")}
    assert len(splits) == 2 and id_of("tiny", "door") not in splits


@pytest.mark.parametrize(
    ("env", "first"),
    [
        ("door", [0.022669034, 0.14447433, 0.019333838, 0.084314145, 0.049733818]),
        ("push", [0.062281001, 0.059378084, 0.043109674, 1.0]),
    ],
)
def test_shapes_all_collects_the_shapes_of_before_the_split(env: str, first: list) -> None:
    """A shard's first shape, as the code before the split existed collected it (seed 3)."""
    cfg = Config(env=env, n=6, views=1, res=16, seed=3, shapes="all", workers=1)
    shard = collect.shard((dataclasses.asdict(cfg), 0, 6))
    np.testing.assert_allclose(shard["shape_params"][0], first, rtol=1e-7)


def test_collect_test_shapes_records_the_split(tmp_path: Path) -> None:
    from nerfrl.envs import ENVS
    from nerfrl.store import Store
    from tests.conftest import cli, run_cli

    args = ("collect", "mug", "--n", "8", "--res", "16", "--workers", "1")
    data = cli(tmp_path, *args, "--shapes", "test")
    a = Store(tmp_path).find("collect", data)
    assert a.manifest["params"]["shapes"] == "test"
    g = zarr.open_group(str(a.path / "data.zarr"), mode="r")
    assert g.attrs["shapes"] == "test"
    shapes = g["shape_params"][:].astype(np.float64)
    assert len(np.unique(shapes, axis=0)) == 8  # mug: a new shape every sample
    assert all(ENVS["mug"].in_test_region(s) for s in shapes)
    code, _, err = run_cli(tmp_path, *args, "--shapes", "val")
    assert code == 2 and "shapes = 'val' is invalid; valid: train, test, all" in err
    code, _, err = run_cli(tmp_path, *args, "--shapes", "train", "--single-shape")
    assert code == 2 and "single_shape has one shape" in err


def test_import_is_light() -> None:
    code = (
        "import sys, nerfrl.stages.collect; print('mujoco' in sys.modules, 'torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.slow
def test_a_killed_collect_resumes_with_the_same_bytes_and_id(tmp_path: Path) -> None:
    """Kill a collect after its first shards, rerun it: the finished shards are reused and the
    dataset equals an uninterrupted run's, byte for byte, under the same id."""
    import os
    import signal
    import time

    from nerfrl.store import Store
    from tests.conftest import cli

    args = ("collect", "push", "--n", str(16 * collect.SHARD), "--res", "16", "--workers", "1")
    killed = tmp_path / "killed"
    killed.mkdir()
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfrl", "--store", str(killed), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(killed.glob(".tmp/*-resume/shards/shard_*[0-9].npz")):
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    left = list(killed.glob(".tmp/*-resume/shards/shard_*[0-9].npz"))
    assert left and not Store(killed).artifacts(), "killed before the first shard or after the end"
    resumed = cli(killed, *args)
    whole = tmp_path / "whole"
    whole.mkdir()
    assert cli(whole, *args) == resumed
    a, b = Store(killed).find("collect", resumed), Store(whole).find("collect", resumed)
    assert 1 <= a.manifest["metrics"]["shards_reused"] < 16 == a.manifest["metrics"]["shards"]
    assert b.manifest["metrics"]["shards_reused"] == 0 and not (a.path / "shards").exists()
    x, y = _arrays(a.path), _arrays(b.path)
    assert sorted(x) == sorted(y) and all(np.array_equal(x[k], y[k]) for k in x)
    assert not list(killed.glob(".tmp/*"))  # the finished build took its work folder along
