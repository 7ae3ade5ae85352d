import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from nerfrl import stages
from nerfrl.errors import ConfigError
from nerfrl.names import ENV_REVISIONS
from nerfrl.rl.policy import PolicyInfo, env_kwargs
from nerfrl.stages import ppo, split_params
from nerfrl.store import artifact_id, canonical_json
from tests.rl.conftest import TINY_PPO, install_doubles

TINY = TINY_PPO


def tiny_encoder_run(monkeypatch: pytest.MonkeyPatch, root: Path) -> tuple[Path, dict, object]:
    """A ppo artifact on the test env and (spy) test encoder (shared with the eval tests)."""
    enc, enc_dir = install_doubles(monkeypatch, root)
    out = root / "ppo"
    out.mkdir()
    cfg = ppo.Config(env="tiny", views=2, res=16, n_envs=1, normalize=True, **TINY)
    return out, ppo.run(cfg, {"encoder": enc_dir}, out), enc


def spy_envs(monkeypatch: pytest.MonkeyPatch) -> tuple[list[dict], list[np.ndarray]]:
    """(the keywords of every env the stages make, every shape those envs draw): in-process
    only, so runs need n_envs=1 (shared with the eval tests)."""
    import nerfrl.envs
    from nerfrl.envs.scene import NerfrlEnv

    made: list[dict] = []
    drawn: list[np.ndarray] = []
    real_make, real_sample = nerfrl.envs.make, NerfrlEnv.sample_shape

    def make(name: str, **kwargs: object) -> NerfrlEnv:
        made.append(kwargs)
        return real_make(name, **kwargs)

    def sample_shape(env: NerfrlEnv) -> np.ndarray:
        drawn.append(real_sample(env))
        return drawn[-1]

    monkeypatch.setattr(nerfrl.envs, "make", make)
    monkeypatch.setattr(NerfrlEnv, "sample_shape", sample_shape)
    return made, drawn


def test_keypoints_run_on_test_shapes_trains_and_evaluates_on_them(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from nerfrl.envs.door import DoorEnv

    made, drawn = spy_envs(monkeypatch)
    cfg = ppo.Config(env="door", state="keypoints", n_envs=1, shapes="test", **TINY)
    ppo.run(cfg, {}, tmp_path)
    assert made and all(kw["shapes"] == "test" for kw in made)
    assert len(drawn) > 3 and all(DoorEnv.in_test_region(s) for s in drawn)
    assert PolicyInfo.read(tmp_path).env_kwargs["shapes"] == "test"


def test_shapes_split_enters_the_id_and_needs_the_multi_shape_env() -> None:
    stage = stages.load("ppo")
    cfg = stage.resolve("cpu", "door", [("flag", {"env": "door", "state": "keypoints"})]).cfg
    assert "shapes" not in split_params(cfg)[0] and "shapes" not in env_kwargs(4, 64, False, None)
    train = dataclasses.replace(cfg, shapes="train")
    assert split_params(train)[0]["shapes"] == "train"
    assert env_kwargs(4, 64, False, None, "train")["shapes"] == "train"
    with pytest.raises(ConfigError, match="valid: train, test, all"):
        dataclasses.replace(cfg, shapes="held-out")
    for single in ({"state": "pose"}, {"single_shape": True}):
        with pytest.raises(ConfigError, match="single-shape run"):
            dataclasses.replace(cfg, shapes="test", **single)


def test_encoder_run_writes_curve_checkpoints_and_policy_info(monkeypatch, tmp_path: Path) -> None:
    from nerfrl.experiment.plan import checkpoint_steps

    out, metrics, _ = tiny_encoder_run(monkeypatch, tmp_path)
    for name in ("curve.csv", "curve.json", "curve.png", "checkpoints.json", "ppo.json"):
        assert (out / name).stat().st_size > 0
    curve = json.loads((out / "curve.json").read_text())
    assert [p["step"] for p in curve] == [0, 64, 128]
    cks = json.loads((out / "checkpoints.json").read_text())
    assert [c["step"] for c in cks] == [64, 128]
    assert all((out / "checkpoints" / c["path"]).is_file() for c in cks)
    cfg = ppo.Config(**PolicyInfo.read(out).config)  # what experiment curves evaluate
    assert checkpoint_steps(cfg) == [*(str(c["step"]) for c in cks[:-1]), "last"]
    info = PolicyInfo.read(out)
    assert info.method == metrics["method"] == "NeRF-RL comp.+image" and info.dim == 8
    assert info.env == "tiny" and info.normalize and info.env_kwargs["views"] == 2
    assert str(tmp_path) not in (out / "ppo.json").read_text()  # no path inside an artifact
    assert metrics["steps"] == 128 and metrics["final_success"] == curve[-1]["success_rate"]
    assert metrics["best_success"] == max(p["success_rate"] for p in curve)


def test_config_must_match_encoder_spec(monkeypatch, tmp_path: Path) -> None:
    _, enc_dir = install_doubles(monkeypatch, tmp_path)
    with pytest.raises(ValueError, match="env: config push vs encoder tiny"):
        ppo.run(ppo.Config(env="push", views=2, res=16), {"encoder": enc_dir}, tmp_path)
    with pytest.raises(ValueError, match="views: config 4 vs encoder 2"):
        ppo.run(ppo.Config(env="tiny", res=16), {"encoder": enc_dir}, tmp_path)
    with pytest.raises(ValueError, match="encoder input"):
        ppo.run(ppo.Config(), {}, tmp_path)
    with pytest.raises(ValueError, match="not both"):
        ppo.run(
            ppo.Config(env="tiny", views=2, res=16, state="keypoints"),
            {"encoder": enc_dir},
            tmp_path,
        )


def test_keypoints_and_random_runs_on_push(tmp_path: Path) -> None:
    kp = tmp_path / "kp"
    kp.mkdir()
    m = ppo.run(ppo.Config(env="push", state="keypoints", n_envs=1, **TINY), {}, kp)
    assert m["method"] == "Keypoints" and m["steps"] == 128 and m["steps_per_s"] > 0
    assert json.loads((kp / "ppo.json").read_text())["dim"] == 27  # 9 keypoints x 3
    rnd = tmp_path / "rnd"
    rnd.mkdir()
    m = ppo.run(ppo.Config(env="push", state="random", n_envs=1, **TINY), {}, rnd)
    curve = json.loads((rnd / "curve.json").read_text())
    assert m["method"] == "Random" and [p["step"] for p in curve] == [0, 64, 128]
    assert json.loads((rnd / "checkpoints.json").read_text()) == []


def test_presets_are_config_fields_and_module_conventions() -> None:
    names = {f.name for f in dataclasses.fields(ppo.Config)}
    assert all(set(p) <= names for p in ppo.PRESETS.values())
    assert env_kwargs(4, 64, False, "pose")["single_shape"] is True


def real_frozen_dir(root: Path) -> Path:
    """A freeze-style directory around nerfrl.models' image encoder with random weights."""
    import torch

    from nerfrl.models import build_encoder

    kwargs = {"objects": 2, "res": [32, 32], "latent": 16, "hidden": 32, "norm": "batch"}
    torch.manual_seed(0)
    d = root / "frozen_real"
    d.mkdir()
    torch.save(build_encoder("image", kwargs).eval().state_dict(), d / "encoder.pt")
    spec = {"env": "push", "objects": ["box", "pusher"], "views": 2, "res": [32, 32]}
    (d / "encoder.json").write_text(
        json.dumps({"encoder": "image", "decoder": "comp-nerf", "kwargs": kwargs, "spec": spec})
    )
    return d


def test_real_frozen_encoder_on_push(tmp_path: Path) -> None:
    from nerfrl.stages import eval as ev

    enc_dir = real_frozen_dir(tmp_path)
    out = tmp_path / "ppo"
    out.mkdir()
    cfg = ppo.Config(
        env="push", views=2, res=32, n_envs=1, device="cpu", **{**TINY, "eval_episodes": 1}
    )
    m = ppo.run(cfg, {"encoder": enc_dir}, out)
    assert m["method"] == "NeRF-RL comp.+image" and m["steps"] == 128
    assert json.loads((out / "ppo.json").read_text())["dim"] == 2 * 16
    ev_out = tmp_path / "eval"
    ev_out.mkdir()
    e = ev.run(
        ev.Config(episodes=1, mask_perturb="low", n_envs=1, device="cpu"),
        {"policy": out, "policy.encoder": enc_dir},
        ev_out,
    )
    assert e["episodes"] == 1 and e["method"] == "NeRF-RL comp.+image"


def test_version_1_freeze_without_norm_loads_with_groupnorm(tmp_path: Path) -> None:
    """Freezes written before the `norm` option hold GroupNorm weights and no `norm` kwarg."""
    import torch

    from nerfrl.models import build_encoder
    from nerfrl.models.frozen import FrozenEncoder

    kwargs = {"objects": 2, "res": [32, 32], "latent": 16, "hidden": 32}
    torch.save(
        build_encoder("image", {**kwargs, "norm": "group"}).state_dict(), tmp_path / "encoder.pt"
    )
    spec = {"env": "push", "objects": ["box", "pusher"], "views": 2, "res": [32, 32]}
    (tmp_path / "encoder.json").write_text(
        json.dumps({"encoder": "image", "kwargs": kwargs, "spec": spec})
    )
    frozen = FrozenEncoder.load(tmp_path)
    assert isinstance(frozen.encoder.cnn.bn1, torch.nn.GroupNorm) and frozen.dim == 32


def test_ppo_hyperparameters_enter_the_id_only_when_changed() -> None:
    """The PPO settings added for the screens leave every earlier id as it was (this literal is
    the id of door keypoints at the cpu preset before they existed); a changed one is a new id."""
    stage = stages.load("ppo")

    def id_of(**flags: object) -> str:
        cfg = stage.resolve(
            "cpu", "door", [("flag", {"env": "door", "state": "keypoints", **flags})]
        ).cfg
        return artifact_id("ppo", stage.version, split_params(cfg)[0], {})

    assert id_of() == "f6acb172a63e4ee677167b3be31d2a0c6f70ead6fbf4baea54f2c76cc2cf6b0a"
    assert id_of(learning_rate=3e-4, ent_coef=0.0) == id_of()
    assert id_of(learning_rate=1e-3) != id_of()
    assert stage.config(**split_params(stage.config(ent_coef=0.01))[0]).ent_coef == 0.01


def test_env_revision_enters_ids_of_its_env_only() -> None:
    params = {"env": "mug", "state": "keypoints"}
    assert ENV_REVISIONS["mug"] >= 1 and "door" not in ENV_REVISIONS
    plain = {"stage": "ppo", "version": 3, "params": params, "inputs": {}}
    assert (
        artifact_id("ppo", 3, params, {})
        != hashlib.sha256(canonical_json(plain).encode()).hexdigest()
    )
    door = {**params, "env": "door"}
    assert (
        artifact_id("ppo", 3, door, {})
        == hashlib.sha256(canonical_json({**plain, "params": door}).encode()).hexdigest()
    )


def test_a_killed_run_resumes_to_the_same_curve_under_the_same_id(tmp_path: Path) -> None:
    """SIGKILL a ppo run after its first resume points, rerun it: it goes on from the last one
    and ends as an uninterrupted run does, and `gc` keeps its work until then."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from nerfrl.store import Store
    from tests.conftest import cli, cli_out

    args = ("ppo", "--state", "keypoints", "--env", "door", "--preset", "tiny")
    args += ("--steps", "2048", "--n-steps", "64", "--eval-every", "512", "--n-envs", "1")
    killed = tmp_path / "killed"
    killed.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfrl", "--store", str(killed), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    status: dict = {}
    while time.time() < deadline and proc.poll() is None:
        found = list(killed.glob(".tmp/*-resume/resume.json"))
        if found and (status := json.loads(found[0].read_text() or "{}")).get("step", 0) >= 512:
            break
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert status and not Store(killed).artifacts(), "killed before a resume point or after the end"
    assert "resumes it" in cli_out(killed, "gc")
    resumed = cli(killed, *args)
    whole = tmp_path / "whole"
    whole.mkdir()
    assert cli(whole, *args) == resumed
    a, b = Store(killed).find("ppo", resumed), Store(whole).find("ppo", resumed)
    assert (
        a.manifest["metrics"]["resumed_from"] >= 512 and b.manifest["metrics"]["resumed_from"] == 0
    )
    assert (a.path / "curve.csv").read_bytes() == (b.path / "curve.csv").read_bytes()
    assert Store(killed).verify(a) == [] and not list(killed.glob(".tmp/*"))
    assert not {"resume.pkl", "resume.json"} & {f["path"] for f in a.manifest["files"]}
