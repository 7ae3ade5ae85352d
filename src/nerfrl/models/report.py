"""The representation report: does an encoder know the scene? Measured on held-out samples.

Reconstruction: PSNR over the loss region (the union mask dilated as the decoder trains it) and
over the whole image, beside two predictors that know nothing: the all-black image and the
training set's mean target per view. A decoder that does not beat the mean image has learned no
scene. State: per-object probes that read each object's own pose from that object's latent,
linear (ridge) and nonlinear (k nearest neighbours), R^2 per target.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from nerfrl.models import nerf
from nerfrl.models.data import Dataset
from nerfrl.models.decoders.base import Decoder
from nerfrl.models.probe import SPREAD, r2, ridge_predict, standardise

Targets = dict[str, dict[str, np.ndarray]]  # object -> target name -> [N] values


def loss_region(masks: Tensor, dilate: int) -> Tensor:
    """Union of the object masks dilated by `dilate` pixels. masks [..., m, H, W] -> [..., H, W]."""
    union = masks.float().amax(-3)
    shape = union.shape
    flat = union.reshape(-1, 1, *shape[-2:])
    return (nerf.grow(flat, dilate) > 0).reshape(shape)


def psnr_of(mse: float) -> float:
    """PSNR of images in [0, 1] from a mean squared error."""
    return float(-10.0 * math.log10(max(mse, 1e-10)))


def masked_mse(pred: Tensor, target: Tensor, region: Tensor | None) -> float:
    """Mean squared error pooled over the region's pixels (all pixels when None).

    pred, target: [..., H, W, 3]; region: [..., H, W] bool."""
    err = (pred.float() - target.float()).pow(2).sum(-1)
    if region is None:
        return float(err.mean() / 3)
    n = region.float().sum()
    return float((err * region).sum() / (3 * n.clamp_min(1)))


def reconstruction_report(
    recon: Tensor, target: Tensor, masks: Tensor, mean_image: Tensor, dilate: int
) -> dict[str, float]:
    """PSNR of `recon` and of the black / mean-image predictors, in the loss region and overall.

    recon, target: [B, V, H, W, 3]; masks [B, V, m, H, W]; mean_image [V, H, W, 3]."""
    region = loss_region(masks, dilate)
    mean = mean_image.expand_as(target)
    black = torch.zeros_like(target)
    out: dict[str, float] = {}
    for name, pred in (("", recon), ("black_", black), ("mean_", mean)):
        out[f"{name}psnr_region"] = psnr_of(masked_mse(pred, target, region))
        out[f"{name}psnr_full"] = psnr_of(masked_mse(pred, target, None))
    out["psnr_region_gain"] = out["psnr_region"] - out["mean_psnr_region"]
    return out


def knn_predict(x: np.ndarray, y: np.ndarray, x_test: np.ndarray, k: int = 5) -> np.ndarray:
    """Mean target of the k nearest fit samples (Euclidean, standardised features)."""
    a, t = standardise(x, x_test)
    d = (t**2).sum(1)[:, None] - 2 * t @ a.T + (a**2).sum(1)[None]
    near = np.argpartition(d, min(k, len(a) - 1), axis=1)[:, :k]
    return y[near].mean(1)


def mlp_predict(
    x: np.ndarray, y: np.ndarray, x_test: np.ndarray, hidden: int = 64, steps: int = 400
) -> np.ndarray:
    """A two-layer ReLU MLP fit by full-batch Adam (weight decay, fixed steps, seeded) on
    standardised features and targets: a nonlinear probe that, unlike kNN, can ignore latent
    dimensions that carry nothing."""
    a, t = (torch.from_numpy(v).float() for v in standardise(x, x_test))
    mu, sd = y.mean(0), np.where(y.std(0) > SPREAD, y.std(0), 1.0)
    target = torch.from_numpy((y - mu) / sd).float()
    gen = torch.Generator().manual_seed(0)
    dims = [a.shape[1], hidden, hidden, target.shape[1]]
    layers = [torch.nn.Linear(i, o) for i, o in zip(dims[:-1], dims[1:], strict=True)]
    for layer in layers:
        bound = 1 / math.sqrt(layer.in_features)
        with torch.no_grad():
            layer.weight.uniform_(-bound, bound, generator=gen)
            layer.bias.zero_()
    net = torch.nn.Sequential(layers[0], torch.nn.ReLU(), layers[1], torch.nn.ReLU(), layers[2])
    opt = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-3)
    with torch.enable_grad():
        for _ in range(steps):
            loss = (net(a) - target).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return net(t).numpy() * sd + mu


PROBES: dict[str, Callable[..., np.ndarray]] = {
    "linear": ridge_predict,
    "knn": knn_predict,
    "mlp": mlp_predict,
}


def probe_report(
    z_fit: np.ndarray, t_fit: Targets, z_test: np.ndarray, t_test: Targets, objects: list[str]
) -> dict[str, float]:
    """R^2 of every probe for every object's targets, read from that object's latent alone.

    z_*: [N, m', k] latents (m' = 1 for a global encoder: every object is read from it)."""
    out: dict[str, float] = {}
    for j, obj in enumerate(objects):
        if obj not in t_fit:
            continue
        col = j if z_fit.shape[1] == len(objects) else 0
        x, xt = z_fit[:, col].astype(np.float64), z_test[:, col].astype(np.float64)
        names = [k for k, v in t_fit[obj].items() if v.std() > 1e-9]  # fixed objects: nothing
        if not names:
            continue
        y = np.stack([t_fit[obj][k] for k in names], 1).astype(np.float64)
        y_test = np.stack([t_test[obj][k] for k in names], 1)
        for probe, fn in PROBES.items():
            pred = fn(x, y, xt)
            for i, name in enumerate(names):
                out[f"{probe}_{obj}_{name}"] = r2(pred[:, i], y_test[:, i])
    return out


def summarise_probes(probes: dict[str, float]) -> dict[str, float]:
    """Mean R^2 per probe over every target (NaN targets skipped)."""
    out = {}
    for probe in PROBES:
        vals = [v for k, v in probes.items() if k.startswith(probe + "_") and np.isfinite(v)]
        if vals:
            out[f"{probe}_r2_mean"] = float(np.mean(vals))
    return out


def probe_targets(
    env: str, state: np.ndarray, keypoints: np.ndarray, objects: list[str]
) -> Targets:
    """Each object's own pose state: the env's `probe_targets`, else (datasets of no known env)
    the coordinates of keypoint j for object j."""
    from nerfrl.envs import ENVS

    if env in ENVS:
        return ENVS[env].probe_targets(state, keypoints)
    return {
        obj: {axis: keypoints[:, j, i] for i, axis in enumerate("xyz")}
        for j, obj in enumerate(objects)
        if j < keypoints.shape[1]
    }


REPORT_MESH_RES = 32  # the report's marching-cubes grid per axis (render --mesh: 64)


class Reporter:
    """The report of one dataset's held-out episodes, prepared once and applied to a model at
    every checkpoint: fixed samples from as many held-out episodes as there are samples, fixed
    pixels (half uniform over the image, half inside the loss region), the training split's
    mean target, and probe targets (fit on training samples, scored on held-out ones); with
    `geometry` > 0, the simulator's solids of that many of the samples, which each NeRF latent's
    surface is scored against.

    Rendering every pixel of every view at every report would be slow on a CPU; 256 pixels per
    view of 48 samples estimate both PSNRs closely enough to tell checkpoints apart.
    """

    def __init__(
        self,
        ds: Dataset,
        train_idx: np.ndarray,
        val_idx: np.ndarray,
        samples: int = 48,
        pixels: int = 128,
        fit: int = 2000,
        seed: int = 0,
        geometry: int = 0,
    ) -> None:
        from nerfrl.models.data import to_batch

        rng = np.random.default_rng(seed)
        held = val_idx if len(val_idx) else train_idx
        eps = rng.permutation(np.unique(ds.episode[held]))
        pick = [rng.choice(held[ds.episode[held] == e]) for e in eps[:samples]]
        while len(pick) < min(samples, len(held)):  # fewer episodes than samples
            pick.append(rng.choice(np.setdiff1d(held, pick)))
        self.ds, self.pick = ds, np.array(pick)
        self.dilate = max(1, round(ds.spec.res[0] * 29 / 180))  # the authors' 29 px at 180 px
        self.batch = to_batch(ds, self.pick)
        b, v, h, w, _ = self.batch.images.shape
        region = loss_region(self.batch.masks, self.dilate).flatten(2).float()
        g = torch.Generator().manual_seed(seed)
        uniform = torch.randint(0, h * w, (b, v, pixels), generator=g)
        inside = torch.multinomial(region.flatten(0, 1) + 1e-12, pixels, True, generator=g)
        self.pixels = torch.cat([uniform, inside.reshape(b, v, pixels)], -1)  # [B, V, 2P]
        self.n_uniform = pixels
        pix = nerf.pixel_centres(h, w)[self.pixels]
        self.origins, self.dirs = nerf.camera_rays(
            self.batch.cameras.reshape(b * v, 3, 4), pix.reshape(b * v, 2 * pixels, 2)
        )
        self.target = self._gather(self.batch.target)
        # which object (or the background) each loss-region pixel shows: where the error is
        owner = self.batch.masks.flatten(3).gather(
            3, self.pixels[:, :, None, pixels:].expand(-1, -1, self.batch.masks.shape[2], -1)
        )
        covered = owner.amax(2) > 0.5
        self.region_owner = torch.where(covered, owner.argmax(2), -1)  # [B, V, P]
        some = train_idx[:2000]
        mean = (ds.images[some] / 255.0 * ds.masks[some].any(2)[..., None]).mean(0)
        mean_image = self._gather(torch.from_numpy(mean).float()[None].expand(b, -1, -1, -1, -1))
        # the predictors that know nothing score the same at every report
        self.baselines = self._psnrs("mean_", mean_image) | self._psnrs("black_", 0 * self.target)
        self.fit_idx = rng.choice(train_idx, min(fit, len(train_idx)), replace=False)
        self.test_idx = held
        objects = list(ds.spec.objects)
        self.objects = objects
        self.targets = None
        if ds.state is not None and ds.keypoints is not None:
            t = probe_targets(ds.spec.env, ds.state, ds.keypoints, objects)
            self.targets = t
        self.solids = self._solids(self.pick[:geometry]) if geometry else []

    def _solids(self, idx: np.ndarray) -> list[dict[str, Any]]:
        """Ground truth of the geometry samples (object -> solid); none for datasets of no
        known env."""
        from nerfrl.envs import ENVS, make
        from nerfrl.envs.geometry import sample_geometry

        ds = self.ds
        if ds.spec.env not in ENVS or ds.shape_params is None or ds.state is None:
            return []
        env = make(ds.spec.env, views=ds.spec.views, res=ds.spec.res)
        try:
            return [
                sample_geometry(env, ds.shape_params[i], ds.state[i], ds.keypoints[i]) for i in idx
            ]
        finally:
            env.close()

    def _gather(self, images: Tensor) -> Tensor:
        """[B, V, H, W, 3] -> the fixed pixels [B, V, 2P, 3]."""
        b, v, h, w, _ = images.shape
        flat = images.reshape(b, v, h * w, 3)
        return flat.gather(2, self.pixels[..., None].expand(-1, -1, -1, 3))

    def _psnrs(self, name: str, pred: Tensor) -> dict[str, float]:
        u = self.n_uniform
        full = float((pred[:, :, :u] - self.target[:, :, :u]).pow(2).mean())
        region = float((pred[:, :, u:] - self.target[:, :, u:]).pow(2).mean())
        return {f"{name}psnr_region": psnr_of(region), f"{name}psnr_full": psnr_of(full)}

    def error_shares(self, pred: Tensor) -> dict[str, float]:
        """Each object's (and the background's) share of the loss region's squared error:
        `error_share_<object>`, `error_share_background`, summing to 1."""
        err = (pred[:, :, self.n_uniform :] - self.target[:, :, self.n_uniform :]).pow(2).sum(-1)
        total = float(err.sum().clamp_min(1e-12))
        owners = {name: j for j, name in enumerate(self.objects)} | {"background": -1}
        return {
            f"error_share_{name}": float(err[self.region_owner == j].sum()) / total
            for name, j in owners.items()
        }

    def geometry(self, field: Decoder, z: Tensor) -> dict[str, float]:
        """Volumetric IoU, Chamfer and centroid error (mm) of each latent's surface against the
        simulator's geometry (models.mesh.geometry_report) on the first geometry samples."""
        from nerfrl.envs.geometry import merged
        from nerfrl.models import mesh

        if z.shape[1] == 1 < len(self.objects):  # a global latent: one solid of every object
            scenes, objects = [merged(s) for s in self.solids], ["scene"]
        else:
            scenes, objects = self.solids, self.objects
        return mesh.geometry_report(field, z, scenes, objects, res=REPORT_MESH_RES)

    @torch.no_grad()
    def __call__(
        self, model: torch.nn.Module, device: torch.device | str = "cpu", probes: bool = True
    ) -> dict[str, float]:
        """The report of `model` (an AutoEncoder) in eval mode, the probes too unless `probes`
        is False (their fit and test samples are disjoint only in a split dataset); the model
        is left as it was."""
        was = model.training
        model.eval()
        try:
            out: dict[str, float] = {}
            dec = model.decoder
            if dec.reconstructs:
                b = self.batch
                z = model.encoder(b.images.to(device), b.masks.to(device), b.cameras.to(device))
                pred = self._render(dec, z, device)
                out |= self._psnrs("", pred)
                out |= self.baselines
                out["psnr_region_gain"] = out["psnr_region"] - out["mean_psnr_region"]
                out |= self.error_shares(pred)
                if self.solids and dec.has_field:
                    out |= self.geometry(dec, z[: len(self.solids)])
            if probes and self.targets is not None:
                out |= self.probes(model.encoder, device)
            return out
        finally:
            model.train(was)

    def _render(self, dec: Decoder, z: Tensor, device: torch.device | str) -> Tensor:
        """The fixed pixels [B, V, 2P, 3] as `dec` draws them: its rays alone where it can."""
        b, v, p = self.pixels.shape
        if dec.renders_rays:
            zz = z.repeat_interleave(v, 0)
            o, d = self.origins.to(device), self.dirs.to(device)
            step = max(1, 4096 // p)
            cols = [
                dec.render_rays(zz[i : i + step], o[i : i + step], d[i : i + step], False)[0]
                for i in range(0, b * v, step)
            ]
            return torch.cat(cols).reshape(b, v, p, 3).clamp(0, 1).cpu()
        return self._gather(dec.reconstruct(z, self.batch.cameras.to(device)).clamp(0, 1).cpu())

    def probes(
        self, encoder: torch.nn.Module, device: torch.device | str = "cpu"
    ) -> dict[str, float]:
        """Per-object linear and kNN probes, fit on training samples, scored on held-out ones."""
        assert self.targets is not None
        z_fit = encode_all(encoder, self.ds, self.fit_idx, device)
        z_test = encode_all(encoder, self.ds, self.test_idx, device)
        pick = lambda idx: {o: {k: v[idx] for k, v in t.items()} for o, t in self.targets.items()}  # noqa: E731
        pr = probe_report(z_fit, pick(self.fit_idx), z_test, pick(self.test_idx), self.objects)
        return pr | summarise_probes(pr)


def encode_all(
    encoder: torch.nn.Module, ds: Dataset, idx: np.ndarray, device: torch.device | str = "cpu"
) -> np.ndarray:
    """Latents [N, m', k] of samples `idx`, in chunks (the encoder's current mode)."""
    from nerfrl.models.data import to_batch

    order = np.argsort(idx, kind="stable")  # in store order: a streamed chunk is read once
    out = []
    for i in range(0, len(idx), 64):
        b = to_batch(ds, idx[order[i : i + 64]], device)
        out.append(encoder(b.images, b.masks, b.cameras).float().cpu().numpy())
    z = np.concatenate(out)
    z[order] = z.copy()
    return z
