"""The representation report: PSNR beside trivial predictors, per-object probes, the Reporter."""

import numpy as np
import pytest
import torch

from nerfrl.models import build_model
from nerfrl.models import report as R
from nerfrl.models.data import Dataset, split
from tests.conftest import tiny


def test_loss_region_is_the_dilated_union() -> None:
    masks = torch.zeros(1, 2, 9, 9, dtype=torch.bool)
    masks[0, 0, 4, 4] = True
    masks[0, 1, 0, 0] = True
    region = R.loss_region(masks, 1)
    assert region.shape == (1, 9, 9) and int(region.sum()) == 9 + 4
    assert region[0, 3:6, 3:6].all() and not region[0, 2, 4]


def test_reconstruction_report_puts_recon_beside_black_and_mean() -> None:
    torch.manual_seed(0)
    target = torch.rand(2, 1, 8, 8, 3) * 0.5
    masks = torch.zeros(2, 1, 1, 8, 8, dtype=torch.bool)
    masks[..., 2:5, 2:5] = True
    out = R.reconstruction_report(target + 0.01, target, masks, target.mean(0), dilate=1)
    assert out["psnr_region"] == pytest.approx(40.0, abs=0.01)  # an error of 0.01 everywhere
    assert out["black_psnr_full"] == pytest.approx(R.psnr_of(float(target.pow(2).mean())))
    assert out["mean_psnr_region"] < out["psnr_region"]
    assert out["psnr_region_gain"] == pytest.approx(out["psnr_region"] - out["mean_psnr_region"])


def test_probes_read_linear_and_nonlinear_state_and_skip_fixed_objects() -> None:
    rng = np.random.default_rng(0)
    n = 600
    z = rng.normal(size=(n, 2, 4))
    lin = z[:, 0] @ np.array([1.0, -2.0, 0.5, 0.0])
    ring = np.sin(2 * z[:, 1, 0]) + z[:, 1, 1] ** 2  # nonlinear in object 1's latent only
    targets = {"a": {"lin": lin}, "b": {"ring": ring, "fixed": np.ones(n)}}
    fit, test = np.arange(500), np.arange(500, n)

    def pick(idx: np.ndarray) -> dict:
        return {o: {k: v[idx] for k, v in t.items()} for o, t in targets.items()}

    out = R.probe_report(z[fit], pick(fit), z[test], pick(test), ["a", "b"])
    assert out["linear_a_lin"] > 0.99 and out["knn_b_ring"] > 0.6 > out["linear_b_ring"]
    assert out["mlp_b_ring"] > 0.6 and out["mlp_a_lin"] > 0.9
    assert "linear_b_fixed" not in out  # a fixed object has nothing to read
    shuffled = R.probe_report(z[fit][::-1], pick(fit), z[test], pick(test), ["a", "b"])
    assert shuffled["linear_a_lin"] < 0.1  # latents that do not match their targets score ~0
    summary = R.summarise_probes(out)
    assert summary["linear_r2_mean"] == pytest.approx(
        (out["linear_a_lin"] + out["linear_b_ring"]) / 2
    )


def test_reporter_scores_a_model_on_held_out_episodes(dataset: Dataset) -> None:
    torch.manual_seed(0)
    train, val = split(dataset.episode, 0.34, 0)
    reporter = R.Reporter(dataset, train, val, samples=4, pixels=16, fit=4)
    assert set(dataset.episode[reporter.pick]) <= set(dataset.episode[val])
    model = build_model(tiny(encoder="image", decoder="comp-nerf"), dataset.spec).train()
    out = reporter(model)
    assert model.training  # the report leaves the model's mode as it was
    for key in ("psnr_region", "psnr_full", "mean_psnr_region", "black_psnr_full", "knn_r2_mean"):
        assert np.isfinite(out[key]), key
    assert {"linear_red_x", "knn_blue_z"} <= set(out)  # synthetic spheres: keypoint j, object j
    assert out == reporter(model)  # fixed samples, pixels and probe sets


def test_error_shares_say_which_object_holds_the_region_error(dataset: Dataset) -> None:
    train, val = split(dataset.episode, 0.34, 0)
    reporter = R.Reporter(dataset, train, val, samples=4, pixels=64, fit=4)
    first = reporter.region_owner == 0
    assert first.any() and (reporter.region_owner == -1).any()
    pred = reporter.target.clone()
    pred[:, :, reporter.n_uniform :][first] += 0.3  # wrong only on the first object's pixels
    shares = reporter.error_shares(pred)
    assert set(shares) == {f"error_share_{o}" for o in (*reporter.objects, "background")}
    assert shares[f"error_share_{reporter.objects[0]}"] == pytest.approx(1.0)
    assert sum(shares.values()) == pytest.approx(1.0)
    out = reporter(build_model(tiny(encoder="image", decoder="comp-nerf"), dataset.spec))
    assert sum(out[f"error_share_{o}"] for o in (*reporter.objects, "background")) == (
        pytest.approx(1.0)
    )
