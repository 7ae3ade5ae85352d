"""Dataset schema round trip, batching, and the field encoder's box."""

from pathlib import Path

import numpy as np

from nerfrl.models import field_box
from nerfrl.models.data import Dataset, epoch_batches, load, read_spec, to_batch, write_synthetic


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
