"""`nerfrl board`: TensorBoard over the event files a ppo run writes while it trains."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from nerfrl import board, stages
from nerfrl.rl.policy import PolicyInfo
from nerfrl.rl.ppo import TENSORBOARD
from nerfrl.store import Artifact, Store
from tests.conftest import run_cli
from tests.rl.conftest import TINY_PPO, install_doubles


@pytest.fixture
def store(tmp_path: Path) -> Store:
    (tmp_path / "store").mkdir()
    return Store(tmp_path / "store")


def tiny_ppo(store: Store, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Artifact:
    """A keypoints run on the test env, built through the store."""
    install_doubles(monkeypatch, tmp_path)
    stage = stages.load("ppo")
    cfg = stage.make_config(
        env="tiny",
        state="keypoints",
        views=2,
        res=16,
        n_envs=1,
        **TINY_PPO,
    )
    return stage.run(store, cfg, {}).artifact


def spec_of(printed: str) -> dict[str, str]:
    """Run name -> folder of the --logdir_spec in a printed tensorboard command."""
    argv = shlex.split(printed.strip())
    assert argv[0] == "tensorboard" and argv[argv.index("--port") + 1] == "6006"
    spec = argv[argv.index("--logdir_spec") + 1]
    return dict(entry.split(":", 1) for entry in spec.split(","))


def test_a_ppo_run_writes_event_files_the_board_shows(
    store: Store, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    a = tiny_ppo(store, monkeypatch, tmp_path)
    assert store.verify(a) == []  # the event files are listed and hashed, complete when listed
    assert any(f["path"].startswith(f"{TENSORBOARD}/") for f in a.manifest["files"])
    code, out, err = run_cli(store.root, "board", "--print")
    assert code == 0, err
    folder = spec_of(out)[f"tiny Keypoints seed 0 {a.id[:8]}"]
    assert Path(folder) == a.path / TENSORBOARD
    events = EventAccumulator(folder)
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"eval/success", "eval/success_low", "eval/success_high", "eval/return"} <= tags
    assert "train/value_loss" in tags and "rollout/ep_rew_mean" in tags
    curve = json.loads((a.path / "curve.json").read_text())
    assert [e.step for e in events.Scalars("eval/success")] == [p["step"] for p in curve]
    code, out, _ = run_cli(store.root, "board", a.id[:8], "--port", "7007", "--print")
    assert code == 0 and "--port 7007" in out and a.id[:8] in out


def test_a_run_still_training_shows_from_its_work_folder(store: Store) -> None:
    id = "ab" * 32
    work = store.tmp / f"{id}-0123abcd"
    (work / board.EVENTS).mkdir(parents=True)
    info = PolicyInfo({"env": "push", "seed": 3}, "Keypoints", None, 27, {})
    info.write(work)
    with store.lock(id):  # its builder is alive
        code, out, err = run_cli(store.root, "board", "--print")
        assert code == 0, err
        assert spec_of(out) == {f"push Keypoints seed 3 {id[:8]}": str(work / board.EVENTS)}
    code, _, err = run_cli(store.root, "board", "--print")  # its builder died: a leftover
    assert code == 2 and "no ppo runs with TensorBoard event files" in err


def test_names_lose_the_separators_of_logdir_spec(tmp_path: Path) -> None:
    PolicyInfo({"env": "push", "seed": 0}, "Conv. c, untrained: x", None, 8, {}).write(tmp_path)
    assert board.run_name(tmp_path, "0123456789") == "push Conv. c  untrained  x seed 0 01234567"


def test_bad_board_input_is_one_line_exit_2(store: Store) -> None:
    for args, message in (
        (("board", "--port", "0"), "--port 0 is invalid; valid: 1 to 65535"),
        (("board",), "no ppo runs"),
        (("board", "zzzzzz"), "malformed artifact id"),
    ):
        code, out, err = run_cli(store.root, *args, "--print")
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, args
        assert out == ""


def test_the_event_folder_name_is_the_one_ppo_writes() -> None:
    assert board.EVENTS == TENSORBOARD and board.POLICY == PolicyInfo.FILE
