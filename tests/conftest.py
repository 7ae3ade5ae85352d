"""Fixtures shared across the test packages: the CLI as a function, one tiny chain of every stage
built once per session (the end-to-end, moved-store and bad-input tests read it), a mujoco-free
synthetic dataset (two analytic spheres) and tiny model settings."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import replace
from pathlib import Path

import pytest

from nerfrl import stages
from nerfrl.cli import main
from nerfrl.models.data import Dataset, load
from nerfrl.stages.pretrain import Config
from tests.models.spheres import write_synthetic

PPO = ("--steps", "128", "--eval-every", "64", "--eval-episodes", "1", "--n-envs", "1")
# The cpu preset's image backbone: at the tests' 16 px a tenth of ResNet-18's time (13 s -> 1 s
# for 32 steps); tests about something else than the paper's CNN use it (as config fields and
# as `pretrain` flags).
CONVNET = {"cnn": "convnet", "pool": "flatten", "enc_res": 0}
CONVNET_FLAGS = tuple(x for k, v in CONVNET.items() for x in (f"--{k.replace('_', '-')}", str(v)))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """For `make test`'s two processes (pytest-xdist --dist loadgroup): the tests that read the
    session's `chain` run in one process, which builds it once, and the slow tests start first,
    so that no long test is left running alone at the end."""
    for item in items:
        if "chain" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("chain"))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def run_cli(store: Path, *args: str) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of one command."""
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        code = main(["--store", str(store), *args])
    return code, o.getvalue(), e.getvalue()


def cli(store: Path, *args: str) -> str:
    """Run one command; assert it succeeded; return its last stdout line (the artifact id)."""
    code, out, err = run_cli(store, *args)
    assert code == 0, err
    return out.strip().splitlines()[-1]


def cli_out(store: Path, *args: str) -> str:
    code, out, err = run_cli(store, *args)
    assert code == 0, err
    return out


@pytest.fixture(scope="session")
def chain(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Every stage once through the CLI on a tiny push config: {"store": root, stage: id}."""
    store = tmp_path_factory.mktemp("e2e") / "store"
    store.mkdir()
    data = cli(store, "collect", "push", "--n", "12", "--res", "24", "--workers", "1")
    assert cli(store, "collect", "push", "--n", "12", "--res", "24", "--workers", "2") == data
    pre = cli(
        store,
        "pretrain",
        "--encoder",
        "image",
        "--decoder",
        "comp-nerf",
        "--data",
        data[:8],
        "--epochs",
        "1",
        "--rays",
        "16",
        "--samples",
        "8",
        "--device",
        "cpu",
        "--report-geometry",
        "1",
        *CONVNET_FLAGS,
    )
    frozen = cli(store, "freeze", "--from", pre[:8], "--checkpoint", "last")
    rendered = cli(store, "render", pre[:8], "--sample", "0", "--no-orbit")
    meshed = cli(
        store, "render", pre[:8], "--no-orbit", "--mesh", "--mesh-res", "16", "--geometry", "2"
    )
    reported = cli(store, "render", pre[:8], "--data", data[:8], "--report", "4", "--no-orbit")
    policy = cli(store, "ppo", "--encoder", frozen[:8], *PPO)
    evaluated = cli(store, "eval", "--policy", policy[:8], "--episodes", "2", "--video", "1")
    state = cli(store, "ppo", "--state", "keypoints", "--env", "push", *PPO)
    compared = cli(store, "compare", policy[:8], state[:8])
    return {
        "store": str(store),
        "collect": data,
        "pretrain": pre,
        "freeze": frozen,
        "render": rendered,
        "mesh": meshed,
        "report": reported,
        "ppo": policy,
        "eval": evaluated,
        "state": state,
        "compare": compared,
    }


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Collect-style artifact: 6 samples (3 episodes), 2 views, 16 x 16, perturbed views."""
    root = tmp_path_factory.mktemp("collect")
    write_synthetic(root / "data.zarr", n=6, views=2, res=16, perturbed=True, seed=0)
    return root


@pytest.fixture(scope="session")
def dataset(data_dir: Path) -> Dataset:
    return load(data_dir)


def tiny(**kw: object) -> Config:
    """The tiny preset, shrunk further for unit tests (3 rays x 10 samples-scale)."""
    base = stages.load("pretrain").make_config("tiny")
    small = {"rays": 16, "samples": 10, "width": 32, "depth": 2, "grid": 4, "enc_res": 16}
    return replace(base, **{**small, **kw})  # type: ignore[arg-type]
