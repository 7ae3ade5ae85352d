"""Encoders: parameter count, shapes, camera handling, gradient flow."""

import pytest
import torch

from nerfrl.models import build_model
from nerfrl.models.data import Dataset, to_batch
from nerfrl.models.encoders.convnet import ConvNet
from nerfrl.models.encoders.field import FieldEncoder
from nerfrl.models.encoders.image import ImageEncoder, normalise_cameras
from nerfrl.models.encoders.resnet import Conv, ResNet18, fuse_batchnorm
from tests.conftest import tiny


def test_every_cnn_name_has_its_backbone() -> None:
    from nerfrl.models.encoders.image import BACKBONES
    from nerfrl.names import CNNS

    assert tuple(BACKBONES) == CNNS


def test_resnet18_standard_parameter_count() -> None:
    assert sum(p.numel() for p in ResNet18().parameters()) == 11_176_512
    assert sum(p.numel() for p in ResNet18(classes=1000).parameters()) == 11_689_512
    assert sum(p.numel() for p in ResNet18(norm="group").parameters()) == 11_176_512
    assert ResNet18()(torch.rand(2, 3, 32, 32)).shape == (2, 512)


@pytest.mark.parametrize(("c_in", "size", "stride"), [(8, 1, 1), (8, 2, 1), (8, 2, 2), (4, 3, 1)])
def test_small_input_conv_is_the_same_linear_map(c_in: int, size: int, stride: int) -> None:
    torch.manual_seed(0)
    conv = Conv(c_in, 6, 3, stride, 1, bias=False)
    x = torch.randn(5, c_in, size, size)
    ref = torch.nn.functional.conv2d(x, conv.weight, None, stride, 1)
    with torch.no_grad():
        assert torch.allclose(conv(x), ref, atol=1e-5)
        assert conv._dense  # the dense path ran (3x3 and smaller inputs)
        conv.weight.mul_(-2.0)  # a changed weight must not reuse the old matrix
        assert torch.allclose(conv(x), -2.0 * ref, atol=1e-5)
    assert torch.allclose(conv(x), -2.0 * ref, atol=1e-5)  # with autograd: plain convolution


def test_resnet18_without_autograd_matches_with_autograd() -> None:
    torch.manual_seed(0)
    net, x = ResNet18(norm="group").eval(), torch.rand(3, 3, 32, 32)
    with torch.no_grad():
        fast = net(x)
    assert torch.allclose(fast, net(x), atol=1e-5)


def test_fused_batchnorm_computes_the_same_function() -> None:
    torch.manual_seed(0)
    net, x = ResNet18(), torch.rand(6, 3, 32, 32)
    with torch.no_grad():
        for _ in range(3):  # non-trivial running statistics
            net(torch.rand(8, 3, 32, 32) * 2.0)
    net.eval()
    with torch.no_grad():
        ref = net(x)
        fuse_batchnorm(net)
        fused = net(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert torch.allclose(fused, ref, atol=1e-5) and ref.std() > 0.01


def test_camera_normalisation_is_scale_free() -> None:
    cams = torch.rand(2, 3, 3, 4) + 0.1
    a = normalise_cameras(cams, (16, 16))
    assert a.shape == (2, 3, 12)
    assert torch.allclose(a, normalise_cameras(7.0 * cams, (16, 16)), atol=1e-6)


@pytest.mark.parametrize("compositional", [True, False])
def test_encoder_shapes(dataset: Dataset, compositional: bool) -> None:
    b = to_batch(dataset, [0, 1, 2])
    ws = [list(x) for x in dataset.spec.workspace]
    image = ImageEncoder(2, (16, 16), 8, compositional, enc_res=16)
    field = FieldEncoder(2, (16, 16), ws, 8, compositional, grid=4, features=8)
    want = (3, 2, 8) if compositional else (3, 1, 16)
    for enc in (image, field):
        z = enc(b.images, b.masks, b.cameras)
        assert z.shape == want and torch.isfinite(z).all()


@pytest.mark.parametrize(("norm", "train"), [("batch", False), ("group", True), ("group", False)])
def test_image_encoder_latent_depends_only_on_its_own_scene(
    dataset: Dataset, norm: str, train: bool
) -> None:
    """What the policy sees (eval mode) never depends on the other scenes of a batch; GroupNorm
    keeps that in training too."""
    enc = ImageEncoder(2, (16, 16), 8, enc_res=16, norm=norm).train(train)
    both = to_batch(dataset, [0, 3])
    one = to_batch(dataset, [0])
    z2 = enc(both.images, both.masks, both.cameras)
    z1 = enc(one.images, one.masks, one.cameras)
    assert torch.allclose(z2[:1], z1, atol=1e-5)


def test_field_encoder_sees_grid_points_in_every_view(dataset: Dataset) -> None:
    enc = FieldEncoder(2, (16, 16), [list(x) for x in dataset.spec.workspace], 8, grid=4)
    b = to_batch(dataset, [0])
    g = enc.feature_grid(b.images, b.masks, b.cameras)
    assert g.shape == (1, 2, 33, 4, 4, 4)
    assert torch.allclose(g[:, :, -1], torch.ones(1, 2, 4, 4, 4))  # all views see the workspace


@pytest.mark.parametrize("encoder", ["image", "field"])
def test_gradients_reach_the_encoder(dataset: Dataset, encoder: str) -> None:
    torch.manual_seed(0)
    model = build_model(tiny(encoder=encoder, decoder="comp-nerf"), dataset.spec)
    loss, _ = model.loss(to_batch(dataset, [0, 1]))
    loss.backward()
    grads = [p.grad for p in model.encoder.parameters()]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0


def test_flattened_maps_keep_where_objects_are() -> None:
    assert ResNet18.map_size(150, 200) == (512, 5, 7)  # the authors' 17,920 values per view
    assert ResNet18(pool="none")(torch.rand(1, 3, 150, 200)).shape == (1, 512, 5, 7)
    assert ConvNet().map_size(64, 64) == (128, 4, 4)
    assert ConvNet(norm="group")(torch.rand(2, 3, 64, 64)).shape == (2, 128, 4, 4)
    enc = ImageEncoder(2, (64, 64), 8, enc_res=0, cnn="convnet", pool="flatten", norm="none")
    assert enc.g[0].in_features == 128 * 4 * 4 + 12
    narrow = ImageEncoder(
        2, (64, 64), 8, enc_res=0, cnn="convnet", pool="flatten", norm="group", cnn_width=16
    )
    assert narrow.cnn(torch.rand(2, 3, 64, 64)).shape == (2, 64, 4, 4)
    assert narrow.g[0].in_features == 64 * 4 * 4 + 12
    conv_weights = [p.numel() for n, p in narrow.cnn.named_parameters() if p.ndim == 4]
    assert sum(conv_weights) * 4 == pytest.approx(
        sum(p.numel() for p in enc.cnn.parameters() if p.ndim == 4), rel=0.01
    )  # ~ width^2
    x = torch.zeros(1, 1, 64, 64, 3)
    left, right = torch.zeros(1, 1, 2, 64, 64), torch.zeros(1, 1, 2, 64, 64)
    left[..., 20:30, 5:15], right[..., 20:30, 45:55] = 1, 1
    x[..., :] = 0.9
    cams = torch.eye(3, 4).expand(1, 1, 3, 4) + 0.01
    za, zb = enc(x, left, cams), enc(x, right, cams)
    assert not torch.allclose(za, zb, atol=1e-4)  # the same blob elsewhere: another latent
    with pytest.raises(ValueError, match="valid: resnet18, convnet"):
        ImageEncoder(2, (64, 64), cnn="vgg")
    with pytest.raises(ValueError, match="valid: mean, flatten"):
        ImageEncoder(2, (64, 64), pool="max")


def test_concat_merge_tells_apart_what_the_mean_of_mirrored_views_cancels() -> None:
    # two views that are mirror images of each other (same camera input): a blob at column c in
    # view 0 sits at 60 - c in view 1, so a blob and its mirror give the same pair of images in
    # swapped order. The mean over views cannot tell them apart; the concatenation can.
    torch.manual_seed(0)
    kw = {"enc_res": 0, "cnn": "convnet", "pool": "flatten", "norm": "group"}
    mean = ImageEncoder(1, (64, 64), 8, **kw)
    cat = ImageEncoder(1, (64, 64), 8, merge="concat", n_views=2, **kw)
    assert cat.h[0].in_features == 2 * cat.g[-1].out_features
    images, cams = torch.full((1, 2, 64, 64, 3), 0.9), torch.eye(3, 4).expand(1, 2, 3, 4)

    def masks(col: int) -> torch.Tensor:
        m = torch.zeros(1, 1, 1, 64, 64)
        m[..., 30:34, col : col + 4] = 1
        return torch.cat([m, m.flip(-1)], 1)  # view 1: the mirror image

    with torch.no_grad():
        assert torch.allclose(
            mean(images, masks(12), cams), mean(images, masks(48), cams), atol=1e-6
        )
        assert not torch.allclose(
            cat(images, masks(12), cams), cat(images, masks(48), cams), atol=1e-3
        )
    with pytest.raises(ValueError, match="concat encoder of 2 views got 1"):
        cat(images[:, :1], masks(12)[:, :1], cams[:, :1])
    with pytest.raises(ValueError, match="valid: mean, concat"):
        ImageEncoder(1, (64, 64), merge="sum")


def test_concat_merge_takes_the_datasets_view_count_and_mean_keeps_its_stored_arguments() -> None:
    from nerfrl import stages
    from nerfrl.models import encoder_kwargs
    from nerfrl.models.data import DataSpec

    spec = DataSpec("push", ("box", "pusher"), 3, (32, 32), ((-1, -1, 0), (1, 1, 1)), False, 10)
    make = stages.load("pretrain").make_config
    kw = encoder_kwargs(make("tiny", env="push", merge="concat"), spec)
    assert kw["merge"] == "concat" and kw["n_views"] == 3
    assert "merge" not in encoder_kwargs(make("tiny", env="push"), spec)  # as version 7 stored
    enc = build_model(make("tiny", env="push", merge="concat"), spec).encoder
    assert enc.h[0].in_features == 3 * enc.g[-1].out_features


def test_cnn_width_reaches_the_convnet_and_only_the_convnet() -> None:
    from nerfrl import stages
    from nerfrl.models import encoder_kwargs
    from nerfrl.models.data import DataSpec

    spec = DataSpec("push", ("box", "pusher"), 3, (64, 64), ((-1, -1, 0), (1, 1, 1)), False, 10)
    make = stages.load("pretrain").make_config
    kw = encoder_kwargs(make("tiny", env="push", cnn="convnet", cnn_width=8), spec)
    assert kw["cnn_width"] == 8
    assert build_model(
        make("tiny", env="push", cnn="convnet", cnn_width=8), spec
    ).encoder.cnn.channels == (8, 16, 32, 32)
    assert "cnn_width" not in encoder_kwargs(make("tiny", env="push", cnn="resnet18"), spec)


def test_paper_preset_builds_the_authors_architecture() -> None:
    from nerfrl import stages
    from nerfrl.models.data import DataSpec
    from nerfrl.names import ENV_NAMES

    spec = DataSpec(
        "door",
        ("door", "pusher"),
        4,
        (150, 200),
        ((-0.27, -0.27, 0.0), (0.34, 0.03, 0.3)),
        False,
        10,
    )
    cfg = stages.load("pretrain").make_config("paper", env="door")
    for env in ENV_NAMES:  # the authors' 29 px at 180 px, at the rows the paper collect renders
        rows = stages.load("collect").make_config("paper", env=env).size[0]
        dilate = stages.load("pretrain").make_config("paper", env=env).dilate
        assert dilate == round(29 * rows / 180), env
    model = build_model(cfg, spec)
    enc, field = model.encoder, model.decoder.field
    assert enc.g[0].in_features == 512 * 5 * 7 + 12 and enc.g[0].out_features == 128
    assert enc.cnn.pool == "none" and enc.size == (150, 200)
    assert field.freqs == 0 and field.embed[0].in_features == 3 and field.inp.in_features == 64
    assert [field.inp.out_features, *(m.out_features for m in field.hidden)] == [300, 300, 300]
    assert field.out.out_features == 4 and field.lat.in_features == 64
    assert model.decoder.samples == 100 and model.decoder.sampler.fg_fraction == 1.0
