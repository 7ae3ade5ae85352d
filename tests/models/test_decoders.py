"""Decoders: shapes of renders, hierarchical sampling, ray sampling from the masks."""

import torch

from nerfrl import nerf
from nerfrl.models.data import Dataset, to_batch
from nerfrl.models.decoders import ConvDecoder, NerfDecoder


def decoder(dataset: Dataset, **kw: object) -> NerfDecoder:
    ws = [list(x) for x in dataset.spec.workspace]
    return NerfDecoder(8, (16, 16), ws, rays=12, samples=6, width=16, depth=2, **kw)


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


def test_hierarchical_sampling_trains(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset, hierarchical=True, importance=4)
    z = torch.randn(2, 2, 8, requires_grad=True)

    class Fixed(torch.nn.Module):
        def forward(self, *_: torch.Tensor) -> torch.Tensor:
            return z

    loss, metrics = dec.loss(Fixed(), to_batch(dataset, [0, 1]))
    loss.backward()
    assert torch.isfinite(loss) and z.grad is not None and z.grad.abs().sum() > 0


def test_foreground_rays_come_from_the_dilated_mask(dataset: Dataset) -> None:
    torch.manual_seed(0)
    dec = decoder(dataset, fg_fraction=1.0, dilate=1)
    dec.rays = 200
    b = to_batch(dataset, [0, 1])
    mask = b.masks[:, 0].amax(1)
    idx = dec.sample_pixels(mask, b.cameras[:, 0])
    dilated = torch.nn.functional.max_pool2d(mask[:, None], 3, 1, 1)[:, 0].flatten(1)
    assert dilated.gather(1, idx).all()


def test_conv_decoder_image_size_for_any_resolution() -> None:
    for res in ((16, 16), (24, 24)):
        dec = ConvDecoder(8, res)
        out = dec.decode(torch.randn(2, 3, 8), torch.rand(2, 4, 3, 4) + 0.1)
        assert out.shape == (2, 4, *res, 3)
