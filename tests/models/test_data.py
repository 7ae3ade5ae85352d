"""Dataset schema round trip (of the test spheres), batching, streaming from Zarr, and the field
encoder's box."""

import threading
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfrl.errors import ConfigError
from nerfrl.models import data, field_box
from nerfrl.models.data import (
    Dataset,
    big_bytes,
    epoch_batches,
    load,
    prefetch,
    read_spec,
    to_batch,
)
from nerfrl.models.train import train
from tests.conftest import tiny
from tests.models.spheres import write_synthetic


def test_synthetic_dataset_follows_the_schema(data_dir: Path, dataset: Dataset) -> None:
    spec = read_spec(data_dir)
    assert spec.objects == ("red", "blue") and spec.views == 2 and spec.res == (16, 16)
    assert spec.perturbed and dataset.perturbed_images is not None
    assert dataset.images.dtype == np.uint8 and dataset.images.shape == (6, 2, 16, 16, 3)
    assert dataset.masks.dtype == bool and dataset.masks.shape == (6, 2, 2, 16, 16)
    assert dataset.masks.any(axis=(0, 1, 3, 4)).all()  # both objects visible somewhere
    assert (dataset.images[~dataset.masks.any(2)] == 0).all()  # black background


def test_same_seed_same_bytes(tmp_path: Path, dataset: Dataset) -> None:
    again = load(write_synthetic(tmp_path / "d.zarr", n=6, views=2, res=16, perturbed=True))
    assert np.array_equal(again.images, dataset.images)
    assert np.array_equal(again.cameras, dataset.cameras)


def test_batches_cover_each_index_once_and_scale_images(dataset: Dataset) -> None:
    idx = np.arange(7)
    batches = epoch_batches(idx, 3, np.random.default_rng(0))
    assert [len(b) for b in batches] == [3, 3, 1]
    assert sorted(np.concatenate(batches).tolist()) == idx.tolist()
    b = to_batch(dataset, np.array([1, 0]))
    assert b.images.max() <= 1.0 and b.images.dtype.is_floating_point
    assert np.allclose(b.images[0].numpy(), dataset.images[1] / 255.0)
    assert (b.target <= b.images).all()


def test_field_box_is_a_centred_cube_or_the_workspace(dataset: Dataset) -> None:
    lo, hi = np.array(field_box(dataset.spec, 0.5))
    assert np.allclose(hi - lo, 0.5)
    assert np.allclose((lo + hi) / 2, np.mean(dataset.spec.workspace, axis=0))
    assert field_box(dataset.spec, 0.0) == [list(x) for x in dataset.spec.workspace]


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """10 samples in chunks of 4 (the last chunk short), perturbed views included."""
    root = tmp_path_factory.mktemp("chunked")
    return write_synthetic(root / "data.zarr", n=10, views=2, res=16, perturbed=True, chunk=4)


def test_streamed_arrays_index_like_the_arrays_in_memory(chunked: Path) -> None:
    mem, st = load(chunked, "memory"), load(chunked, "stream", cache_mb=0.01)
    assert st.streamed and not mem.streamed and st.masks.dtype == bool
    for name in ("images", "masks", "perturbed_images", "perturbed_masks"):
        a, b = getattr(mem, name), getattr(st, name)
        assert b.shape == a.shape and len(b) == len(a)
        for key in (
            3,
            -1,
            slice(2, 9),
            np.array([9, 0, 4, 4, 1]),
            (slice(0, 6), slice(0, 1)),
            (np.array([7, 2]), 1),
        ):
            assert np.array_equal(b[key], a[key]), (name, key)


def test_the_chunk_cache_stays_within_its_budget(chunked: Path) -> None:
    one_chunk = 4 * 2 * 16 * 16 * 3  # images: 4 samples x 2 views x 16 x 16 x RGB
    st = load(chunked, "stream", cache_mb=2.5 * one_chunk / 2**20)
    for i in np.random.default_rng(0).integers(0, 10, 40):
        st.images[int(i)]
        assert st.cache is not None and st.cache.bytes <= st.cache.max_bytes
    assert st.cache.hits > 0 and st.cache.misses >= 3  # 3 chunks, 2 held at a time
    assert 2 * one_chunk <= st.cache.peak_bytes <= st.cache.max_bytes


def test_auto_streams_what_does_not_fit_in_half_the_free_memory(
    chunked: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    need = big_bytes(chunked)
    assert need == 10 * 2 * 16 * 16 * (3 + 2) * 2  # images + masks, plain and perturbed
    monkeypatch.setattr(data, "available_memory", lambda: 2 * need)
    assert not load(chunked).streamed
    monkeypatch.setattr(data, "available_memory", lambda: 2 * need - 1)
    assert load(chunked).streamed
    with pytest.raises(ConfigError, match="valid: auto, memory, stream"):
        load(chunked, "disk")


def test_prefetch_keeps_the_order_and_hands_errors_on() -> None:
    items = [np.array([i]) for i in range(20)]
    assert [int(y) for _, y in prefetch(items, lambda x: x[0] * 2)] == list(range(0, 40, 2))

    def fails(x: np.ndarray) -> int:
        if x[0] == 5:
            raise ValueError("broken sample 5")
        return int(x[0])

    with pytest.raises(ValueError, match="broken sample 5"):
        list(prefetch(items, fails))
    before = threading.active_count()
    for _ in prefetch(items, fails, depth=1):
        break  # an early stop ends the worker too
    assert threading.active_count() == before


def test_streamed_training_gives_the_same_encoder(
    chunked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tiny(
        encoder="image",
        decoder="comp-nerf",
        epochs=1,
        batch=3,
        val_samples=2,
        checkpoints=(1,),
        device="cpu",
    )
    runs = {}
    for how in ("memory", "stream"):
        ds = replace(load(chunked, how, cache_mb=0.02), state=None)  # no probes: faster
        m = train(cfg, ds, tmp_path / how, progress=False)
        assert m["loader"] == how
        runs[how] = torch.load(tmp_path / how / "checkpoints" / "epoch_0001.pt")["model"]
    assert runs["memory"].keys() == runs["stream"].keys()
    assert all(torch.equal(runs["memory"][k], runs["stream"][k]) for k in runs["memory"])
    assert "report:" not in capsys.readouterr().err  # progress=False: quiet
