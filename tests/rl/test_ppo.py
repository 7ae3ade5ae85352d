import json
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfrl.rl.ppo import (
    TENSORBOARD,
    Checkpoint,
    TrainSettings,
    best_checkpoint,
    random_curve,
    read_curve,
    train,
    write_curve,
)
from nerfrl.rl.resume import RESUME_FILE, ResumePoint
from nerfrl.rl.wrapper import EncoderFeatures, StateFeatures
from nerfrl.stages.ppo import Config
from nerfrl.store import RESUME_STATUS
from tests.rl.conftest import TINY_PPO, ProjectionEncoder, make_tiny

TINY = TrainSettings.of(Config(seed=0, **TINY_PPO))


def test_tiny_ppo_on_latents_writes_curve_and_checkpoints(
    tmp_path: Path, encoder: ProjectionEncoder
) -> None:
    fn = partial(make_tiny, ("images", "masks", "cameras"))
    res = train(fn, EncoderFeatures(encoder), TINY, tmp_path, n_envs=2, progress=False)
    assert res.steps == 128
    assert [p.step for p in res.curve] == [0, 64, 128]
    assert all(p.eval_episodes == 2 and 0.0 <= p.success_rate <= 1.0 for p in res.curve)
    assert res.curve[-1].episodes >= 128 // 16  # 16-step episodes at most
    assert [c.step for c in res.checkpoints] == [64, 128]
    for c in res.checkpoints:
        assert (tmp_path / "checkpoints" / c.path).stat().st_size > 1000
    write_curve(res.curve, tmp_path)
    assert read_curve(tmp_path) == res.curve
    header = (tmp_path / "curve.csv").read_text().splitlines()[0]
    assert header == "step,success_rate,mean_return,episodes,eval_episodes"
    assert res.steps_per_s > 0


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a run's TensorBoard event files: tag -> [(step, value)]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / TENSORBOARD))
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def test_training_writes_sb3_and_eval_scalars_for_tensorboard(tmp_path: Path) -> None:
    fn = partial(make_tiny, ("keypoints",))
    res = train(fn, StateFeatures("keypoints", 6), TINY, tmp_path, n_envs=1, progress=False)
    found = scalars(tmp_path)
    assert "rollout/ep_rew_mean" in found and "train/value_loss" in found
    assert [step for step, _ in found["eval/success"]] == [p.step for p in res.curve]
    assert [v for _, v in found["eval/success"]] == pytest.approx(
        [p.success_rate for p in res.curve]
    )
    assert [v for _, v in found["eval/return"]] == pytest.approx([p.mean_return for p in res.curve])
    for (_, low), (_, mid), (_, high) in zip(
        found["eval/success_low"], found["eval/success"], found["eval/success_high"], strict=True
    ):
        assert 0.0 <= low <= mid <= high <= 1.0 and high - low > 0.1  # 2 episodes: a wide interval


def test_training_is_deterministic_given_seed(tmp_path: Path) -> None:
    fn = partial(make_tiny, ("keypoints",))
    a = train(fn, StateFeatures("keypoints", 6), TINY, tmp_path / "a", n_envs=1, progress=False)
    b = train(fn, StateFeatures("keypoints", 6), TINY, tmp_path / "b", n_envs=1, progress=False)
    assert a.curve == b.curve


def test_a_killed_run_resumes_to_the_uninterrupted_result(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from stable_baselines3 import PPO

    s = TrainSettings.of(
        Config(seed=1, **{**TINY_PPO, "steps": 256, "n_steps": 16, "batch_size": 16})
    )
    fn, feats = partial(make_tiny, ("keypoints",)), StateFeatures("keypoints", 6)
    whole = train(fn, feats, s, tmp_path / "whole", n_envs=1, progress=False)
    saved: list[int] = []
    write = ResumePoint.write

    def write_then_die(point: ResumePoint, work: Path, total: int) -> None:
        write(point, work, total)
        saved.append(point.progress["num_timesteps"])
        if len(saved) == 3:
            raise KeyboardInterrupt  # killed between two evaluations, mid-way

    monkeypatch.setattr(ResumePoint, "write", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(fn, feats, s, tmp_path / "cut", n_envs=1, progress=False)
    monkeypatch.setattr(ResumePoint, "write", write)
    assert saved == [16, 32, 48] and (tmp_path / "cut" / RESUME_FILE).is_file()
    assert json.loads((tmp_path / "cut" / RESUME_STATUS).read_text()) == {"step": 48, "of": 256}
    cut = train(fn, feats, s, tmp_path / "cut", n_envs=1, progress=False)
    assert cut.resumed_from == 48 and whole.resumed_from == 0
    assert cut.curve == whole.curve and cut.checkpoints == whole.checkpoints
    assert not {RESUME_FILE, RESUME_STATUS} & {p.name for p in (tmp_path / "cut").iterdir()}
    for c in whole.checkpoints:  # the same policy at every checkpoint, to the last bit
        a, b = (PPO.load(tmp_path / d / "checkpoints" / c.path).policy for d in ("whole", "cut"))
        for (k, x), y in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
            assert torch.equal(x, y), f"{k} at step {c.step}"


def test_an_unreadable_resume_point_starts_the_run_over(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / RESUME_FILE).write_bytes(b"written by another version")
    fn = partial(make_tiny, ("keypoints",))
    res = train(fn, StateFeatures("keypoints", 6), TINY, tmp_path, n_envs=1, progress=False)
    assert res.resumed_from == 0 and [p.step for p in res.curve] == [0, 64, 128]
    assert "cannot resume" in capsys.readouterr().err and not (tmp_path / RESUME_FILE).exists()


def test_random_curve_and_best_checkpoint(tmp_path: Path) -> None:
    fn = partial(make_tiny, ("state",))
    res = random_curve(fn, StateFeatures("state", 4), TINY, tmp_path, n_envs=2)
    assert [p.step for p in res.curve] == [0, 64, 128] and res.checkpoints == []
    assert all(np.isfinite(p.mean_return) for p in res.curve)
    found = scalars(tmp_path)  # the random reference shows in TensorBoard beside trained runs
    assert {"eval/success", "eval/success_low", "eval/success_high", "eval/return"} == set(found)
    assert [v for _, v in found["eval/return"]] == pytest.approx([p.mean_return for p in res.curve])
    ck = [
        Checkpoint(50, "a", 0.2),
        Checkpoint(100, "b", 0.6),
        Checkpoint(150, "c", 0.6),
        Checkpoint(200, "d", 0.4),
    ]
    assert best_checkpoint(ck).path == "c"
