"""A tiny mujoco-free dataset (two analytic spheres) and tiny model settings."""

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from nerfrl.models.data import Dataset, load, write_synthetic
from nerfrl.stages.pretrain import PRESETS, Config


@pytest.fixture(scope="session", autouse=True)
def one_thread() -> None:
    """The test machine is shared: one thread avoids OpenMP spin contention (10x here)."""
    torch.set_num_threads(1)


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
    base = Config(**PRESETS["tiny"])  # type: ignore[arg-type]
    small = {"rays": 16, "samples": 10, "width": 32, "depth": 2, "grid": 4, "enc_res": 16}
    return replace(base, **{**small, **kw})  # type: ignore[arg-type]
