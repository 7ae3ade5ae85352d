"""Freezing: bitwise-deterministic latents, artifact layout, the render stage on top."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfrl.errors import ConfigError
from nerfrl.models.data import load, split
from nerfrl.models.frozen import FrozenEncoder
from nerfrl.stages import freeze, pretrain, render
from tests.conftest import CONVNET, tiny
from tests.models.spheres import write_synthetic


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-epoch image+comp-nerf pretrain artifact on the synthetic spheres."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("chain")
    write_synthetic(root / "collect" / "data.zarr", n=4, views=2, res=16, seed=2)
    out = root / "pretrain"
    out.mkdir()
    pretrain.run(
        tiny(encoder="image", decoder="comp-nerf", epochs=1), {"data": root / "collect"}, out
    )
    return out


def lineage(pretrained: Path) -> dict[str, Path]:
    """What the store hands freeze and render: the pretrain artifact and its data."""
    return {"pretrain": pretrained, "pretrain.data": pretrained.parent / "collect"}


def test_freeze_is_bitwise_deterministic(pretrained: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    metrics = freeze.run(freeze.Config(checkpoint="last"), lineage(pretrained), a)
    freeze.run(freeze.Config(checkpoint="1"), lineage(pretrained), b)
    assert metrics["dim"] == 128 and metrics["method"] == "NeRF-RL comp.+image"
    assert isinstance(metrics["probe_r2"], float)  # the synthetic set has keypoints
    assert (a / "latent_stats.npz").read_bytes() == (b / "latent_stats.npz").read_bytes()
    meta = json.loads((a / "encoder.json").read_text())
    assert meta["spec"]["views"] == 2 and meta["spec"]["res"] == [16, 16]
    assert meta["spec"]["objects"] == ["red", "blue"] and len(meta["spec"]["cameras"]) == 2
    ds = load(pretrained.parent / "collect")
    e1, e2 = FrozenEncoder.load(a), FrozenEncoder.load(b)
    z1 = e1.encode(ds.images, ds.masks, ds.cameras)
    z2 = e2.encode(ds.images, ds.masks, ds.cameras)
    assert z1.dtype == np.float32 and z1.shape == (4, e1.dim) and np.array_equal(z1, z2)
    one = e1.encode(ds.images[1:2], ds.masks[1:2], ds.cameras[1:2])  # batch-independent latents
    assert np.allclose(z1[1:2], one, atol=1e-5)
    assert not e1.encoder.training and not any(p.requires_grad for p in e1.encoder.parameters())
    stats = np.load(a / "latent_stats.npz")
    assert np.allclose(stats["mean"], z1.mean(0), atol=1e-6)


def test_freeze_probes_each_object_on_held_out_episodes_and_another_seed(
    pretrained: Path, tmp_path: Path
) -> None:
    other = tmp_path / "other"
    write_synthetic(other / "data.zarr", n=6, views=2, res=16, seed=9)
    out = tmp_path / "freeze"
    out.mkdir()
    metrics = freeze.run(freeze.Config(probe_fit=3), {**lineage(pretrained), "probe": other}, out)
    probes = json.loads((out / "probes.json").read_text())
    for where in ("heldout", "other"):
        for probe in ("linear", "knn", "mlp"):
            assert f"{where}_{probe}_red_x" in probes and f"{where}_{probe}_blue_z" in probes
            assert metrics[f"{where}_{probe}_r2_mean"] == probes[f"{where}_{probe}_r2_mean"]


def test_freeze_probes_hold_out_the_episodes_the_pretrain_held_out(tmp_path: Path) -> None:
    """A pretrain of another seed and held-out share than 0 and 0.1: the freeze's held-out
    probes are scored on the pretrain's validation episodes (never on ones the encoder trained
    on) and fit on its training episodes."""
    torch.set_num_threads(1)
    write_synthetic(tmp_path / "collect" / "data.zarr", n=20, views=2, res=16, seed=3)
    pre = tmp_path / "pretrain"
    pre.mkdir()
    cfg = tiny(encoder="image", epochs=1, seed=1, val_fraction=0.2, val_samples=2, **CONVNET)
    trained = pretrain.run(cfg, {"data": tmp_path / "collect"}, pre)
    ds = load(tmp_path / "collect")
    sides = split(ds.episode, 0.2, 1)
    assert not np.array_equal(sides[1], split(ds.episode, 0.1, 0)[1])  # the bug would show
    out = tmp_path / "freeze"
    out.mkdir()
    metrics = freeze.run(freeze.Config(probe_fit=6), lineage(pre), out)
    assert metrics["heldout_episodes"] == trained["val_episodes"] == 2
    frozen = FrozenEncoder.load(out)
    z = frozen.encode(ds.images, ds.masks, ds.cameras)
    want = freeze.object_probes(frozen, ds, z, sides, None, 6)
    assert json.loads((out / "probes.json").read_text()) == json.loads(json.dumps(want))


def test_freeze_rejects_unknown_checkpoint(pretrained: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid: best, last"):
        freeze.run(freeze.Config(checkpoint="7"), lineage(pretrained), tmp_path)


def test_freeze_of_a_streamed_dataset_is_the_same(
    pretrained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nerfrl.models import data

    out = {}
    for name, free in (("memory", 2**40), ("stream", 0)):  # auto decides from the free memory
        monkeypatch.setattr(data, "available_memory", lambda free=free: free)
        (tmp_path / name).mkdir()
        freeze.run(freeze.Config(), lineage(pretrained), tmp_path / name)
        out[name] = (tmp_path / name / "latent_stats.npz").read_bytes()
    assert out["memory"] == out["stream"]


def test_render_writes_views_and_orbit(pretrained: Path, tmp_path: Path) -> None:
    metrics = render.run(render.Config(frames=3), lineage(pretrained), tmp_path)
    assert metrics == {"epoch": 1, "views": 2, "frames": 3, "objects": 2}
    from PIL import Image

    views = Image.open(tmp_path / "views.png")
    assert views.size == (2 * 16, 4 * 16)  # input, composed, each object alone
    assert Image.open(tmp_path / "orbit.gif").n_frames == 3


def test_render_reports_on_a_dataset_the_encoder_never_saw(
    pretrained: Path, tmp_path: Path
) -> None:
    """With report, the representation report scores every sample of the input "data" (another
    seed) against that dataset's own mean image; on the pretrain's data, its held-out side."""
    other = tmp_path / "data"
    write_synthetic(other / "data.zarr", n=4, views=2, res=16, seed=7)
    cfg = render.Config(orbit=False, report=4)
    out = {}
    for name, inputs in (
        ("own", lineage(pretrained)),
        ("other", {**lineage(pretrained), "data": other}),
    ):
        (tmp_path / name).mkdir()
        out[name] = render.run(cfg, inputs, tmp_path / name)
        report = json.loads((tmp_path / name / "report.json").read_text())
        assert out[name]["report_psnr_region_gain"] == pytest.approx(
            report["psnr_region"] - report["mean_psnr_region"]
        )
        assert not any("r2" in k for k in report)  # probes are freeze's: fit and test disjoint
    assert out["own"]["report_psnr_region"] != out["other"]["report_psnr_region"]


def test_render_draws_a_decoder_without_a_field_only_at_the_input_views(
    tmp_path: Path,
) -> None:
    write_synthetic(tmp_path / "collect" / "data.zarr", n=4, views=2, res=16, seed=2)
    pre = tmp_path / "pretrain"
    pre.mkdir()
    pretrain.run(
        tiny(encoder="image", decoder="comp-conv", epochs=1), {"data": tmp_path / "collect"}, pre
    )
    with pytest.raises(ConfigError, match="orbit = false"):
        render.check(render.Config(), lineage(pre))
    (tmp_path / "r").mkdir()
    metrics = render.run(render.Config(orbit=False, report=2), lineage(pre), tmp_path / "r")
    assert metrics["frames"] == 0 and "report_psnr_region_gain" in metrics
    assert not any("iou" in k for k in metrics)


def test_orbit_starts_at_the_first_camera() -> None:
    from nerfrl.models import nerf

    eye, target = torch.tensor([1.0, 0.5, 0.7]), torch.tensor([0.0, 0.0, 0.25])
    cam = nerf.look_at(eye, target, 30.0, (16, 16))
    orbit = render.orbit_cameras(cam, [[-0.25, -0.25, 0.0], [0.25, 0.25, 0.5]], 4, (16, 16))
    assert torch.allclose(orbit[0], cam, atol=1e-4)
