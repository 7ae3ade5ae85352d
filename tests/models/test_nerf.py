"""Rendering maths against closed forms, and the camera convention of the README."""

import math

import pytest
import torch

from nerfrl.models import nerf


def slab_rays(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays along +x from x = -1 through the unit box [0, 1] x [-1, 1]^2."""
    origins = torch.tensor([[-1.0, 0.0, 0.0]]).repeat(n, 1)
    origins[:, 1:] = torch.linspace(-0.5, 0.5, n)[:, None]
    return origins, torch.tensor([[1.0, 0.0, 0.0]]).repeat(n, 1)


def test_ray_box_slab_bounds_and_miss() -> None:
    o, d = slab_rays(3)
    lo, hi = torch.tensor([0.0, -1, -1]), torch.tensor([1.0, 1, 1])
    near, far, hit = nerf.ray_box(o, d, lo, hi)
    assert torch.allclose(near, torch.ones(3)) and torch.allclose(far, torch.full((3,), 2.0))
    assert hit.all()
    near, far, hit = nerf.ray_box(o, -d, lo, hi)  # pointing away
    assert not hit.any() and (near == 0).all() and (far == 0).all()


@pytest.mark.parametrize("sigma", [0.5, 3.0])
def test_constant_density_matches_transmittance(sigma: float) -> None:
    o, d = slab_rays(3)
    near, far, _ = nerf.ray_box(o, d, torch.tensor([0.0, -1, -1]), torch.tensor([1.0, 1, 1]))
    t, deltas = nerf.stratified_samples(near, far, 10, perturb=True)
    rgb = torch.tensor([0.2, 0.5, 0.9]).expand(3, 10, 3)
    colour, weights, opacity = nerf.volume_render(torch.full((3, 10), sigma), rgb, deltas)
    expected = 1.0 - math.exp(-sigma * 1.0)  # slab thickness 1
    assert torch.allclose(opacity, torch.full((3,), expected), atol=1e-6)
    assert torch.allclose(colour, torch.tensor([0.2, 0.5, 0.9]) * expected, atol=1e-6)
    # transmittance in front of sample i is exp(-sigma * (distance travelled in the slab))
    travelled = deltas.cumsum(-1) - deltas
    assert torch.allclose(weights, torch.exp(-sigma * travelled) * (1 - torch.exp(-sigma * deltas)))
    assert ((t >= near[:, None]) & (t <= far[:, None])).all()


def test_empty_space_is_black() -> None:
    deltas = torch.full((3, 10), 0.1)
    colour, weights, opacity = nerf.volume_render(torch.zeros(3, 10), torch.rand(3, 10, 3), deltas)
    assert (colour == 0).all() and (weights == 0).all() and (opacity == 0).all()


def test_compose_single_object_is_identity() -> None:
    sigma, rgb = torch.rand(3, 10) * 5, torch.rand(3, 10, 3)
    s, c = nerf.compose(sigma[None], rgb[None])
    assert torch.allclose(s, sigma) and torch.allclose(c, rgb, atol=1e-6)
    deltas = torch.full((3, 10), 0.1)
    assert torch.allclose(
        nerf.volume_render(s, c, deltas)[0], nerf.volume_render(sigma, rgb, deltas)[0], atol=1e-6
    )


def test_compose_is_sigma_weighted_mean() -> None:
    sigma = torch.tensor([[1.0, 0.0], [3.0, 0.0]])  # 2 objects, 2 points; point 2 is empty
    rgb = torch.tensor([[[1.0, 0, 0], [1, 0, 0]], [[0, 0, 1.0], [0, 1, 0]]])
    s, c = nerf.compose(sigma, rgb)
    assert torch.allclose(s, torch.tensor([4.0, 0.0]))
    assert torch.allclose(c[0], torch.tensor([0.25, 0.0, 0.75]))
    assert torch.isfinite(c).all()
    sigma.requires_grad_(True)
    nerf.compose(sigma, rgb)[1].sum().backward()
    assert torch.isfinite(sigma.grad).all()


def test_ray_of_a_projected_point_hits_it() -> None:
    torch.manual_seed(0)
    eye, target = torch.tensor([1.0, -0.7, 0.8]), torch.tensor([0.0, 0.1, 0.2])
    cam = nerf.look_at(eye, target, 40.0, (32, 48))
    points = target + 0.2 * torch.randn(5, 3)
    pix, depth = nerf.project(cam, points)
    assert (depth > 0).all()
    o, d = nerf.camera_rays(cam, pix)
    assert torch.allclose(o[0], eye, atol=1e-5)
    t = ((points - o) * d).sum(-1, keepdim=True)
    assert torch.allclose(o + t * d, points, atol=1e-4)
    # the target projects to the principal point, i.e. the centre between pixel centres
    assert torch.allclose(nerf.project(cam, target[None])[0][0], torch.tensor([24.0, 16.0]))


def test_pixel_centres_follow_the_convention() -> None:
    pix = nerf.pixel_centres(2, 3)
    assert pix.shape == (6, 2)
    assert torch.equal(pix[1], torch.tensor([1.5, 0.5]))  # row 0, col 1
    assert torch.equal(pix[3], torch.tensor([0.5, 1.5]))  # row 1, col 0


def test_positional_encoding_and_chunked() -> None:
    x = torch.rand(7, 3)
    pe = nerf.positional_encoding(x, 4)
    assert pe.shape == (7, 27) and torch.equal(pe[:, :3], x)
    assert torch.allclose(pe[:, 3], torch.sin(torch.pi * x[:, 0]))
    f = nerf.chunked(lambda a, b: a * b, 3)
    assert torch.equal(f(x, x + 1), x * (x + 1))


@pytest.mark.parametrize("radius", [0, 1, 10])
def test_grow_is_the_square_max_pool(radius: int) -> None:
    torch.manual_seed(0)
    masks = (torch.rand(3, 2, 40, 33) > 0.98).float()
    square = torch.nn.functional.max_pool2d(masks, 2 * radius + 1, 1, radius)
    assert torch.equal(nerf.grow(masks, radius), square)
    assert nerf.grow(masks, radius).sum() >= masks.sum()
