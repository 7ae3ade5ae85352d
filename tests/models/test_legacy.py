"""Artifacts of older versions load as the models they were: one test per older format
(`models.legacy`), each rewriting a fresh artifact's files as that version wrote them."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest
import torch

from nerfrl.errors import ConfigError
from nerfrl.models import legacy, nerf
from nerfrl.models.checkpoints import load_checkpoint
from nerfrl.models.data import Dataset, to_batch
from nerfrl.models.decoders.config import DecoderConfig
from nerfrl.models.decoders.nerf import FIELD_CLASSES
from nerfrl.models.encoders.image import ImageEncoder
from nerfrl.models.frozen import FrozenEncoder
from nerfrl.models.legacy import OlderImageEncoder, UnstretchedPosedField
from nerfrl.models.records import EncoderInfo
from nerfrl.stages import pretrain
from tests.conftest import CONVNET, tiny


@pytest.fixture(scope="module")
def posed(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh 1-epoch artifact of a posed MLP field on the convnet encoder."""
    out = tmp_path_factory.mktemp("posed")
    pretrain.run(tiny(encoder="image", epochs=1, pose=True, **CONVNET), {"data": data_dir}, out)
    return out


def today() -> dict[str, Any]:
    """config.json as this release writes it for the default Config."""
    return json.loads(json.dumps(asdict(pretrain.Config())))


def rewritten(
    artifact: Path,
    to: Path,
    config: dict[str, Any] | None = None,
    drop: Iterable[str] = (),
    encoder_kwargs: dict[str, Any] | None = None,
) -> Path:
    """A copy of `artifact` whose config.json has `config` on top and lacks `drop`, and whose
    model.json stores `encoder_kwargs` in place of its own."""
    shutil.copytree(artifact, to)
    saved = json.loads((to / "config.json").read_text())
    saved = {k: v for k, v in {**saved, **(config or {})}.items() if k not in set(drop)}
    (to / "config.json").write_text(json.dumps(saved))
    if encoder_kwargs is not None:
        info = json.loads((to / "model.json").read_text())
        (to / "model.json").write_text(json.dumps({**info, "encoder_kwargs": encoder_kwargs}))
    return to


@pytest.mark.parametrize("version", [1, 2])
def test_version_1_and_2_artifacts_still_load(data_dir: Path, tmp_path: Path, version: int) -> None:
    """Before version 3 config.json named none of the decoder's later fields (they load at
    OLDER_DEFAULTS), and version 1's encoder arguments named no norm: it used GroupNorm."""
    norm = "group" if version == 1 else "batch"
    fresh = tmp_path / "fresh"
    pretrain.run(tiny(encoder="image", epochs=1, norm=norm), {"data": data_dir}, fresh)
    info = json.loads((fresh / "model.json").read_text())
    keep = {"objects", "res", "latent", "compositional", "enc_res"} | (
        {"norm"} if version == 2 else set()
    )
    old = rewritten(
        fresh,
        tmp_path / "old",
        drop=set(legacy.OLDER_DEFAULTS),
        encoder_kwargs={k: v for k, v in info["encoder_kwargs"].items() if k in keep},
    )
    model, _, epoch = load_checkpoint(old, "last")
    width = json.loads((fresh / "config.json").read_text())["width"]
    assert epoch == 1 and model.decoder.field.lat.out_features == width
    assert type(model.encoder.cnn).__name__ == "ResNet18" and model.encoder.pool == "mean"
    norms = {type(m).__name__ for m in model.encoder.cnn.modules()} & {"BatchNorm2d", "GroupNorm"}
    assert norms == {"GroupNorm" if version == 1 else "BatchNorm2d"}


@pytest.mark.parametrize(
    "fields",
    [
        ("condition", "sigma_bias", "rgb_bias", "balance", "mask_weight"),  # before version 3
        ("embed",),  # before version 3
        ("field", "plane_res", "plane_channels"),  # before version 5
        ("pose",),  # before version 6
    ],
)
def test_a_config_that_predates_a_field_loads_it_at_the_value_it_was_built_with(
    fields: tuple[str, ...],
) -> None:
    saved = {k: v for k, v in today().items() if k not in fields}
    cfg = legacy.model_config(saved)
    assert {f: getattr(cfg, f) for f in fields} == {f: legacy.OLDER_DEFAULTS[f] for f in fields}


def test_posed_artifacts_load_with_the_frame_they_trained_in(posed: Path, tmp_path: Path) -> None:
    """Posed fields read points in the frame stretched over the box; versions 6-8 (no
    `pose_frame`, but `hierarchical`, in config.json) and version 9's `pose_frame = "iso"` read
    the unstretched one."""
    versions = {
        "now": {},
        "v6-8": {"hierarchical": False},
        "v9 box": {"hierarchical": False, "pose_frame": "box"},
        "v9 iso": {"hierarchical": False, "pose_frame": "iso"},
    }
    unstretched = {}
    for name, extra in versions.items():
        field = load_checkpoint(rewritten(posed, tmp_path / name, extra), "last")[0].decoder.field
        unstretched[name] = isinstance(field, UnstretchedPosedField)
    assert unstretched == {"now": False, "v6-8": True, "v9 box": False, "v9 iso": True}


def test_the_unstretched_frame_reads_points_unscaled_by_the_box() -> None:
    torch.manual_seed(0)
    inner = FIELD_CLASSES["mlp"](8, DecoderConfig(width=16, depth=2))
    aspect = torch.tensor([1.0, 0.5, 0.5])
    posed = UnstretchedPosedField(inner, 8, aspect)
    with torch.no_grad():  # every object shifted by t, turned 90 deg about z
        posed.head.weight.zero_()
        posed.head.bias.copy_(torch.tensor([0.2, -0.1, 0.05, 0, 1, 0, -1, 0, 0]))
    z, x = torch.randn(1, 2, 8), torch.rand(1, 7, 3) * 2 - 1
    rot = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    local = (x * aspect - torch.tensor([0.2, -0.1, 0.05])) @ rot  # R^T (x - t), no A^-1
    want = inner(local[:, None].expand(1, 2, 7, 3), z)[0]
    assert torch.allclose(posed(x, z)[0], want, atol=1e-5)


def test_the_encoder_loads_from_its_stored_arguments(data_dir: Path, tmp_path: Path) -> None:
    """An encoder is rebuilt from model.json's arguments, not from config.json (where older
    artifacts name options pretrain no longer offers)."""
    fresh = tmp_path / "fresh"
    cfg = tiny(encoder="image", epochs=1, hidden=24, **CONVNET)
    pretrain.run(cfg, {"data": data_dir}, fresh)
    old = rewritten(fresh, tmp_path / "old", {"hidden": 99, "keypoints": 4})
    model = load_checkpoint(old, "last")[0]
    assert model.encoder.g[-1].out_features == 24 and type(model.encoder) is ImageEncoder


def test_removed_balances_load_and_film_says_why_it_does_not() -> None:
    """`balance` edges / colours only drew training rays: their artifacts load. `condition`
    film shaped the field's weights, which no field of this release holds."""
    saved = today()
    for balance in ("edges", "colours"):
        assert legacy.model_config({**saved, "balance": balance}).balance == "pixels"
    with pytest.raises(ConfigError, match="condition 'film', which this release removed"):
        legacy.model_config({**saved, "condition": "film"})


@pytest.mark.parametrize("older", [{"ray_inputs": True}, {"keypoints": 3}])
def test_encoders_of_dropped_options_load_from_pretrain_and_freeze_artifacts(
    posed: Path, tmp_path: Path, dataset: Dataset, older: dict[str, Any]
) -> None:
    """An artifact whose stored encoder arguments name ray inputs or keypoints (options
    pretrain no longer offers) loads as that encoder, as a checkpoint and as a frozen one."""
    torch.manual_seed(0)
    info = json.loads((posed / "model.json").read_text())
    kwargs = {**info["encoder_kwargs"], **older}
    encoder = OlderImageEncoder(**kwargs)
    old = rewritten(posed, tmp_path / "old", encoder_kwargs=kwargs)
    ckpt = old / "checkpoints" / "epoch_0001.pt"
    state = torch.load(ckpt)
    weights = {k: v for k, v in state["model"].items() if not k.startswith("encoder.")}
    weights |= {f"encoder.{k}": v for k, v in encoder.state_dict().items()}
    torch.save({**state, "model": weights}, ckpt)
    loaded = load_checkpoint(old, "last")[0].encoder
    assert type(loaded) is OlderImageEncoder
    b = to_batch(dataset, [0, 1])
    with torch.no_grad():
        want = encoder.eval()(b.images, b.masks, b.cameras)
        assert torch.equal(loaded(b.images, b.masks, b.cameras), want)
    frozen_dir = tmp_path / "freeze"
    frozen_dir.mkdir()
    EncoderInfo(encoder="image", spec={"views": 2}, kwargs=kwargs).write(frozen_dir)
    torch.save(encoder.state_dict(), frozen_dir / "encoder.pt")
    frozen = FrozenEncoder.load(frozen_dir)
    z = frozen.encode(dataset.images[:2], dataset.masks[:2], dataset.cameras[:2])
    assert torch.allclose(torch.from_numpy(z), want.flatten(1), atol=1e-5)


def test_pixel_rays_are_plucker_coordinates_of_each_pixels_ray() -> None:
    eye, target = torch.tensor([0.0, -2.0, 1.0]), torch.tensor([0.0, 0.0, 0.5])
    cam = nerf.look_at(eye, target, 20.0, (8, 8))
    rays = legacy.pixel_rays(cam[None, None], (8, 8))
    assert rays.shape == (1, 1, 6, 8, 8)
    d, moment = rays[0, 0, :3], rays[0, 0, 3:]
    assert torch.allclose(d.norm(dim=0), torch.ones(8, 8), atol=1e-5)
    # the moment is the same from any point of the ray: (eye + t d) x d = eye x d
    assert torch.allclose(
        moment, torch.linalg.cross(eye[:, None, None] + 0.7 * d, d, dim=0), atol=1e-5
    )
    # the ray through the image centre (a pixel corner at 8 x 8) points at the target
    centre = d[:, 3:5, 3:5].sum((1, 2)) / 4
    toward = (target - eye) / (target - eye).norm()
    assert float(centre @ toward / centre.norm()) > 0.999


@pytest.mark.parametrize("rays", [False, True])
def test_ray_inputs_tell_the_cnn_where_its_pixels_look(dataset: Dataset, rays: bool) -> None:
    torch.manual_seed(0)
    enc = OlderImageEncoder(
        objects=2,
        res=(16, 16),
        latent=8,
        enc_res=0,
        cnn="convnet",
        pool="flatten",
        norm="group",
        ray_inputs=rays,
    )
    assert enc.cnn.net[0].in_channels == (9 if rays else 3)
    with torch.no_grad():
        enc.g[0].weight[:, -12:] = 0  # close the camera's path after the CNN
    b = to_batch(dataset, [0, 1])
    moved = b.cameras.clone()
    moved[..., 3] += 0.3
    z, z_moved = enc(b.images, b.masks, b.cameras), enc(b.images, b.masks, moved)
    assert z.shape == (2, 2, 8) and torch.isfinite(z).all()
    assert torch.allclose(z, z_moved) != rays  # only the rays carry the camera into the CNN


def test_spatial_softargmax_finds_each_channels_peak() -> None:
    logits = torch.zeros(1, 2, 4, 6)
    logits[0, 0, 1, 3] = 60.0  # row 1 of 4, column 3 of 6
    xy = legacy.spatial_softargmax(logits)
    assert torch.allclose(xy[0], torch.tensor([0.2, 0.0, -1 / 3, 0.0]), atol=1e-5)


@pytest.mark.parametrize("cnn", ["convnet", "resnet18"])
def test_keypoints_read_the_stride_4_map_beside_the_features(cnn: str) -> None:
    torch.manual_seed(0)
    enc = OlderImageEncoder(
        objects=1,
        res=(64, 64),
        latent=8,
        enc_res=0,
        cnn=cnn,
        pool="flatten",
        norm="group",
        keypoints=3,
    )
    c, h, w = enc.cnn.map_size(64, 64)
    assert enc.g[0].in_features == c * h * w + 2 * 3 + 12
    images, cams = torch.full((1, 1, 64, 64, 3), 0.9), torch.eye(3, 4)[None, None] + 0.01
    points = []
    for col in (20, 22):  # a blob moved by half a stride-4 cell
        masks = torch.zeros(1, 1, 1, 64, 64)
        masks[..., 30:34, col : col + 4] = 1
        x = (images[:, 0] * masks[:, 0, 0, ..., None]).permute(0, 3, 1, 2) - 0.5
        early = enc.cnn.stages(x.contiguous())[0]
        assert early.shape[-2:] == (16, 16)
        points.append(legacy.spatial_softargmax(enc.kp(early)))
    assert not torch.allclose(points[0], points[1], atol=1e-5)
    enc(images, masks, cams).sum().backward()
    assert enc.kp.weight.grad is not None and enc.kp.weight.grad.abs().sum() > 0
