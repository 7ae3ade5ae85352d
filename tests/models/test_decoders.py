"""Decoders: the capability flags, shapes of renders, ray sampling from the masks, fields."""

import pytest
import torch

from nerfrl.models import build_model, nerf
from nerfrl.models.data import Dataset, to_batch
from nerfrl.models.decoders import DECODERS
from nerfrl.models.decoders.config import NerfConfig
from nerfrl.models.decoders.conv import ConvDecoder
from nerfrl.models.decoders.mlp import MlpField
from nerfrl.models.decoders.nerf import FIELD_CLASSES, NerfDecoder
from nerfrl.models.decoders.posed import PosedField, rotation_6d
from nerfrl.models.decoders.triplane import TriplaneField
from nerfrl.models.report import loss_region
from tests.conftest import CONVNET, tiny


def nerf_config(**kw: object) -> NerfConfig:
    """A NeRF decoder's config (the paper's defaults) with the given fields changed."""
    return NerfConfig(**kw)  # type: ignore[arg-type]


class GivenLatent(torch.nn.Module):
    """An encoder that returns the latent it was given (a free or fixed z in its place)."""

    def __init__(self, z: torch.Tensor) -> None:
        super().__init__()
        self.z = z

    def forward(self, *_: torch.Tensor) -> torch.Tensor:
        return self.z


def decoder(dataset: Dataset, **kw: object) -> NerfDecoder:
    ws = [list(x) for x in dataset.spec.workspace]
    return NerfDecoder(8, (16, 16), ws, nerf_config(rays=12, samples=6, width=16, depth=2, **kw))


def test_nerf_reconstruct_shapes_and_black_outside_the_box(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset)
    b = to_batch(dataset, [0])
    z = torch.randn(1, 2, 8)
    img = dec.reconstruct(z, b.cameras)
    assert img.shape == (1, 2, 16, 16, 3) and (img >= 0).all() and (img <= 1).all()
    pix = nerf.pixel_centres(16, 16)
    o, d = nerf.camera_rays(b.cameras[0], pix.expand(2, -1, 2))
    miss = ~nerf.ray_box(o, d, dec.lo, dec.hi)[2]
    assert miss.any() and (img[0].reshape(2, -1, 3)[miss] == 0).all()
    assert dec.render_objects(z, b.cameras).shape == (1, 2, 2, 16, 16, 3)


@pytest.mark.parametrize("name", list(DECODERS))
def test_each_capability_flag_promises_its_method(dataset: Dataset, name: str) -> None:
    """Callers test a decoder's flags, never its attributes: a flag that is set works, one that
    is not raises, and the spec's class answers without building the decoder."""
    torch.manual_seed(0)
    model = build_model(tiny(encoder="image", decoder=name, **CONVNET), dataset.spec).eval()
    dec = model.decoder
    assert type(dec) is DECODERS[name].cls
    b = to_batch(dataset, [0, 1, 2, 3])
    with torch.no_grad():
        z = model.encoder(b.images, b.masks, b.cameras)
    m, cams = z.shape[1], b.cameras[:, :1]
    o, d = nerf.camera_rays(cams[:, 0], nerf.pixel_centres(16, 16)[:5].expand(4, -1, 2))
    calls = {
        "reconstructs": (lambda: dec.reconstruct(z, cams), (4, 1, 16, 16, 3)),
        "renders_rays": (lambda: dec.render_rays(z, o, d, False)[0], (4, 5, 3)),
        "renders_objects": (lambda: dec.render_objects(z, cams), (4, m, 1, 16, 16, 3)),
        "has_field": (lambda: dec.query(o[:, :, None], z)[0], (4, m, 5, 1)),
    }
    for flag, (call, shape) in calls.items():
        if getattr(dec, flag):
            assert call().shape == shape, (name, flag)
        else:
            with pytest.raises(NotImplementedError, match=flag):
                call()
    loss, metrics = model.loss(b)
    assert torch.isfinite(loss) and metrics


@pytest.mark.parametrize("field", ["mlp", "triplane"])
def test_every_field_starts_from_the_density_and_colour_its_biases_set(field: str) -> None:
    cfg = nerf_config(
        field=field, plane_res=8, plane_channels=4, width=16, depth=2, sigma_bias=0.5, rgb_bias=-1.0
    )
    f = FIELD_CLASSES[field](8, cfg)
    head = f.out if field == "mlp" else f.mlp[-1]
    with torch.no_grad():
        head.weight.zero_()  # the head alone decides: its biases through its activations
    sigma, rgb = f(torch.rand(1, 5, 3) * 2 - 1, torch.randn(1, 2, 8))
    assert torch.allclose(sigma, torch.nn.functional.softplus(torch.tensor(0.5)).expand(1, 2, 5))
    assert torch.allclose(rgb, torch.sigmoid(torch.tensor(-1.0)).expand(1, 2, 5, 3))


def test_decoder_weights_keep_the_names_older_checkpoints_hold(dataset: Dataset) -> None:
    """Checkpoints name each field's layers; a refactor that renamed them would stop older
    artifacts from loading."""
    keys = {}
    for name, kw in {
        "mlp": {},
        "triplane": {"field": "triplane", "plane_res": 8},
        "posed": {"pose": True},
    }.items():
        keys[name] = set(decoder(dataset, **kw).state_dict())
    assert {
        "lo",
        "hi",
        "field.inp.weight",
        "field.lat.weight",
        "field.out.weight",
        "field.out.bias",
        "field.hidden.0.weight",
    } <= keys["mlp"]
    assert {"field.start.weight", "field.mlp.4.weight", "field.mlp.4.bias"} <= keys["triplane"]
    assert {"field.head.weight", "field.aspect", "field.inner.out.weight"} <= keys["posed"]


def test_foreground_rays_come_from_the_dilated_mask(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset, fg_fraction=1.0, dilate=1)
    b = to_batch(dataset, [0, 1])
    mask = b.masks[:, 0].amax(1)
    idx = dec.sample_pixels(b.masks[:, 0], b.cameras[:, 0], rays=200)
    dilated = torch.nn.functional.max_pool2d(mask[:, None], 3, 1, 1)[:, 0].flatten(1)
    assert dilated.gather(1, idx).all()


def test_conv_decoder_image_size_for_any_resolution() -> None:
    for res in ((16, 16), (24, 24)):
        dec = ConvDecoder(8, res)
        out = dec.decode(torch.randn(2, 3, 8), torch.rand(2, 4, 3, 4) + 0.1)
        assert out.shape == (2, 4, *res, 3)


def test_conv_autoencoder_does_not_collapse_to_the_black_image(dataset: Dataset) -> None:
    """The targets I o M are mostly black: a sigmoid output saturated there and stayed at the
    all-black image for good (exactly its error from step 20 on); the linear output learns."""
    torch.manual_seed(0)
    cfg = tiny(encoder="image", decoder="comp-conv", **CONVNET)
    model = build_model(cfg, dataset.spec)
    b = to_batch(dataset, list(range(6)))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    for _ in range(30):
        loss, _ = model.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = model.eval().decoder.reconstruct(
            model.encoder(b.images, b.masks, b.cameras), b.cameras
        )
    assert pred.min() >= 0 and pred.max() <= 1  # clamped where it is evaluated
    region = loss_region(b.masks, 1)[..., None].expand_as(b.target)
    mse, black = ((pred - b.target)[region].pow(2).mean(), b.target[region].pow(2).mean())
    print(f"loss-region MSE {mse:.4f}, all-black image {black:.4f}")
    assert mse < 0.5 * black  # > 3 dB better than black


def test_object_balance_gives_a_small_object_its_share_of_rays() -> None:
    ws = [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]
    masks = torch.zeros(1, 2, 32, 32)
    masks[0, 0, 6:16, 6:26] = 1  # a large object
    masks[0, 1, 22, 16] = 1  # a one-pixel one
    cam = nerf.look_at(torch.tensor([0.0, -4.0, 0.0]), torch.zeros(3), 40.0, (32, 32))[None]
    counts = {}
    for balance in ("pixels", "objects"):
        torch.manual_seed(0)
        dec = NerfDecoder(
            8,
            (32, 32),
            ws,
            nerf_config(rays=3000, samples=4, width=8, depth=1, dilate=1, balance=balance),
        )
        idx = dec.sample_pixels(masks, cam)[0]
        own = torch.nn.functional.max_pool2d(masks[:, 1:], 3, 1, 1).flatten()
        counts[balance] = float(own[idx].mean())
    assert counts["pixels"] < 0.06 and counts["objects"] > 0.3  # 1 of 3 shares, not 9 of 273 px


def test_silhouette_term_reaches_the_latents(dataset: Dataset) -> None:
    z = torch.randn(2, 2, 8, requires_grad=True)

    grads = []
    for weight in (0.0, 1.0):
        torch.manual_seed(0)
        dec = decoder(dataset, mask_weight=weight, sigma_bias=0.0, condition="every")
        torch.manual_seed(1)
        loss, metrics = dec.loss(GivenLatent(z), to_batch(dataset, [0, 1]))
        grads.append(torch.autograd.grad(loss, z)[0])
        assert ("silhouette" in metrics) == (weight > 0)
    assert not torch.allclose(grads[0], grads[1])


def test_visible_opacity_shares_the_composed_weights(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset, sigma_bias=1.0)
    b = to_batch(dataset, [0])
    o, d = nerf.camera_rays(b.cameras[0, :1], nerf.pixel_centres(16, 16).expand(1, -1, 2))
    colour, alpha = dec.render_rays(torch.randn(1, 2, 8), o, d, perturb=False)
    assert alpha.shape == (1, 2, 256) and (alpha >= 0).all()
    near, far, hit = nerf.ray_box(o, d, dec.lo, dec.hi)
    assert (alpha.sum(1) <= 1 + 1e-5).all() and (alpha.sum(1)[~hit] == 0).all()


def test_every_layer_conditioning_and_the_authors_field() -> None:
    field = MlpField(8, nerf_config(width=300, depth=3, freqs=0, embed=64))
    assert [m.out_features for m in field.hidden] == [300, 300] and field.out.in_features == 300
    assert field.embed[0].in_features == 3 and field.inp.in_features == 64
    every = MlpField(8, nerf_config(width=16, depth=3, condition="every"))
    assert every.lat.out_features == 3 * 16
    x = torch.rand(1, 5, 3) * 2 - 1
    s1, _ = every(x, torch.zeros(1, 1, 8))
    s2, _ = every(x, torch.ones(1, 1, 8))
    assert not torch.allclose(s1, s2)
    with pytest.raises(ValueError, match="valid: input, every$"):
        MlpField(8, nerf_config(condition="concat"))


def test_every_field_name_has_its_class() -> None:
    from nerfrl.names import FIELDS

    assert tuple(FIELD_CLASSES) == FIELDS


def test_renderable_names_the_decoders_with_a_field() -> None:
    from nerfrl.models.decoders import DECODERS
    from nerfrl.names import RENDERABLE

    assert RENDERABLE == tuple(k for k, d in DECODERS.items() if d.cls.has_field)


def test_reconstructing_names_the_decoders_that_draw_images() -> None:
    from nerfrl.models.decoders import DECODERS
    from nerfrl.names import RECONSTRUCTING

    assert RECONSTRUCTING == tuple(k for k, d in DECODERS.items() if d.cls.reconstructs)


def test_triplane_field_shapes_planes_and_what_a_point_reads() -> None:
    torch.manual_seed(0)
    field = TriplaneField(
        8, nerf_config(field="triplane", plane_res=16, plane_channels=4, width=16)
    )
    z = torch.randn(2, 3, 8)
    assert field.planes(z).shape == (6, 3, 4, 16, 16)
    x = torch.rand(2, 5, 3) * 2 - 1
    sigma, rgb = field(x, z)
    assert sigma.shape == (2, 3, 5) and rgb.shape == (2, 3, 5, 3) and (sigma >= 0).all()
    # a point reads only its three projections: a change to the xy plane far from its (x, y)
    # leaves it as it was
    planes = field.planes(z[:1, :1])
    far = planes.clone()
    far[:, 0, :, :4, :4] += 10.0  # the xy plane's corner at x, y ~ -1
    near_pt = torch.tensor([[[0.8, 0.8, 0.0]]])
    assert torch.allclose(field.read(planes, near_pt), field.read(far, near_pt))
    corner = torch.tensor([[[-0.95, -0.95, 0.0]]])
    assert not torch.allclose(field.read(planes, corner), field.read(far, corner))


def test_triplane_decoder_fits_a_scene_from_a_free_latent(dataset: Dataset) -> None:
    torch.manual_seed(0)
    ws = [list(x) for x in dataset.spec.workspace]
    cfg = nerf_config(
        field="triplane",
        plane_res=16,
        plane_channels=8,
        width=32,
        rays=64,
        samples=12,
        sigma_bias=0.0,
        rgb_bias=0.0,
    )
    dec = NerfDecoder(8, (16, 16), ws, cfg)
    z = torch.zeros(1, 2, 8, requires_grad=True)

    opt = torch.optim.Adam([z, *dec.parameters()], lr=3e-3)
    batch = to_batch(dataset, [0])
    losses = []
    for _ in range(60):
        loss, _ = dec.loss(GivenLatent(z), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-10:]) < 0.5 * sum(losses[:10])


def test_rotation_6d_is_a_rotation_and_the_identity_at_its_initial_value() -> None:
    torch.manual_seed(0)
    rot = rotation_6d(torch.randn(5, 6))
    eye = torch.eye(3).expand(5, 3, 3)
    assert torch.allclose(rot.transpose(1, 2) @ rot, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(5), atol=1e-5)
    assert torch.allclose(rotation_6d(torch.tensor([1.0, 0, 0, 0, 1, 0])), torch.eye(3))


@pytest.mark.parametrize("field", ["mlp", "triplane"])
def test_posed_field_reads_points_in_the_frame_its_latent_names(field: str) -> None:
    torch.manual_seed(0)
    cfg = nerf_config(field=field, plane_res=8, plane_channels=4, width=16, depth=2)
    inner = FIELD_CLASSES[field](8, cfg)
    aspect = torch.tensor([1.0, 0.5, 0.5])
    posed = PosedField(inner, 8, aspect)
    z = torch.randn(1, 2, 8)
    x = torch.rand(1, 7, 3) * 2 - 1
    with torch.no_grad():  # a pose that ignores z: every object shifted by t, turned 90 deg about z
        posed.head.weight.zero_()
        posed.head.bias.copy_(torch.tensor([0.2, -0.1, 0.05, 0, 1, 0, -1, 0, 0]))
    sigma, rgb = posed(x, z)
    rot = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    local = (x * aspect - torch.tensor([0.2, -0.1, 0.05])) @ rot / aspect  # A^-1 R^T (x - t)
    want_sigma, want_rgb = inner(local[:, None].expand(1, 2, 7, 3), z)
    assert sigma.shape == (1, 2, 7) and rgb.shape == (1, 2, 7, 3)
    assert torch.allclose(sigma, want_sigma, atol=1e-5) and torch.allclose(rgb, want_rgb, atol=1e-5)


def test_posed_field_at_the_identity_pose_is_its_inner_field_over_the_whole_box() -> None:
    """A box that is not a cube: at the identity pose the tri-plane must read the same points as
    without the pose, its whole grid, not a middle band of its short axes."""
    torch.manual_seed(0)
    cfg = nerf_config(field="triplane", plane_res=8, plane_channels=4, width=16, depth=2)
    inner = FIELD_CLASSES["triplane"](8, cfg)
    posed = PosedField(inner, 8, torch.tensor([1.0, 0.47, 0.49]))  # door's workspace
    with torch.no_grad():
        posed.head.weight.zero_()
    z = torch.randn(1, 2, 8)
    x = torch.rand(1, 7, 3) * 2 - 1
    sigma, rgb = posed(x, z)
    want_sigma, want_rgb = inner(x[:, None].expand(1, 2, 7, 3), z)
    assert torch.allclose(sigma, want_sigma, atol=1e-5) and torch.allclose(rgb, want_rgb, atol=1e-5)


def test_posed_decoder_trains_its_pose_head(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset, pose=True, sigma_bias=0.0, rgb_bias=0.0)
    assert isinstance(dec.field, PosedField)
    z = torch.randn(1, 2, 8)

    loss, _ = dec.loss(GivenLatent(z), to_batch(dataset, [0]))
    loss.backward()
    assert dec.field.head.weight.grad is not None and dec.field.head.weight.grad.abs().sum() > 0
