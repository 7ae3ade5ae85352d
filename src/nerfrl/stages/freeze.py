"""Stage `freeze`: export a pretrained encoder (one checkpoint) for RL, with latent statistics.

torch is imported inside run() so that the CLI starts fast.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from nerfrl.errors import check_fields
from nerfrl.names import method_label

if TYPE_CHECKING:
    import numpy as np

    from nerfrl.models.data import Dataset
    from nerfrl.models.frozen import FrozenEncoder

VERSION = 4  # bumped whenever one config would now build a different artifact
INPUTS: dict[str, str] = {"pretrain": "pretrain"}  # optional "probe": a collect artifact
SUMMARY: tuple[str, ...] = ("checkpoint",)


@dataclass(frozen=True)
class Config:
    """Which checkpoint of the pretrain artifact to freeze."""

    checkpoint: str = "best"  # best | last | an epoch number, e.g. "30"
    probe_fit: int = 2000  # training samples the per-object probes are fit on
    device: str = "auto"  # auto | cpu | cuda (not part of the artifact id)

    def __post_init__(self) -> None:
        check_fields(self, positive=("probe_fit",))


PRESETS: dict[str, dict[str, object]] = {"tiny": {}, "cpu": {}, "paper": {}}


def check(cfg: Config, inputs: dict[str, Path]) -> None:
    """Before anything is built: the checkpoint exists."""
    from nerfrl.models.checkpoints import checkpoint_epoch

    checkpoint_epoch(Path(inputs["pretrain"]), cfg.checkpoint)


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Write encoder.pt (eval-mode state dict), encoder.json, latent_stats.npz and probes.json;
    report the latents' spread, a linear probe of the keypoints (models.probe) and per-object
    probes of each object's pose (models.report) on held-out episodes and, given inputs["probe"]
    (a dataset collected with another seed), on that dataset."""
    import numpy as np
    import torch

    from nerfrl.models.checkpoints import load_checkpoint
    from nerfrl.models.data import load, split
    from nerfrl.models.device import resolve_device, set_threads
    from nerfrl.models.frozen import FrozenEncoder
    from nerfrl.models.probe import ridge_r2
    from nerfrl.models.records import EncoderInfo

    set_threads()
    pre = Path(inputs["pretrain"])
    data_dir = Path(inputs["pretrain.data"])
    model, info, epoch = load_checkpoint(pre, cfg.checkpoint)
    encoder = model.encoder.eval()
    torch.save(encoder.state_dict(), out_dir / "encoder.pt")
    ds = load(data_dir)
    spec = {
        **{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(ds.spec).items()},
        "cameras": ds.cameras[0].tolist(),
    }
    spec.pop("n")
    spec.pop("perturbed")
    method = method_label(info["encoder"], info["decoder"])
    pretrain_cfg = json.loads((pre / "config.json").read_text())
    EncoderInfo(
        encoder=info["encoder"],
        spec=spec,
        decoder=info["decoder"],
        kwargs=info["encoder_kwargs"],
        method=method,
        checkpoint=epoch,
        dim=int(encoder.m_lat * encoder.k),
        config=pretrain_cfg,
    ).write(out_dir)
    frozen = FrozenEncoder.load(out_dir, device=str(resolve_device(cfg.device)))
    z = frozen.encode(ds.images, ds.masks, ds.cameras)
    std = z.std(0)
    np.savez(out_dir / "latent_stats.npz", mean=z.mean(0), std=np.where(std > 1e-8, std, 1.0))
    probe = None if ds.keypoints is None else ridge_r2(z, ds.keypoints, ds.episode)
    metrics = {
        "epoch": epoch,
        "dim": frozen.dim,
        "samples": len(z),
        "method": method,
        "latent_std_mean": float(std.mean()),
        "probe_r2": probe,
    }
    if ds.state is not None and ds.keypoints is not None:
        other = load(Path(inputs["probe"])) if "probe" in inputs else None
        # the pretrain's own split: its held-out episodes are the ones the encoder never saw
        sides = split(ds.episode, pretrain_cfg["val_fraction"], pretrain_cfg["seed"])
        probes = object_probes(frozen, ds, z, sides, other, cfg.probe_fit)
        (out_dir / "probes.json").write_text(json.dumps(probes, indent=1))
        metrics |= {k: v for k, v in probes.items() if k.endswith("_r2_mean")}
        metrics["heldout_episodes"] = len(np.unique(ds.episode[sides[1]]))
    return metrics


def object_probes(
    frozen: FrozenEncoder,
    ds: Dataset,
    z: np.ndarray,
    sides: tuple[np.ndarray, np.ndarray],
    other: Dataset | None,
    fit: int,
) -> dict[str, float]:
    """Per-object probes of latents `z` of `ds`, fit on up to `fit` samples of the training side
    of `sides` (the pretrain's train and held-out sample indices); scored on its held-out
    episodes ("heldout_*") and on `other` ("other_*", a dataset of another seed)."""
    import numpy as np

    from nerfrl.models.report import probe_report, probe_targets, summarise_probes

    objects = list(ds.spec.objects)
    m = frozen.encoder.m_lat
    lat = z.reshape(len(z), m, -1)
    train, held = sides
    rng = np.random.default_rng(0)
    fit_idx = rng.choice(train, min(fit, len(train)), replace=False)
    targets = probe_targets(ds.spec.env, ds.state, ds.keypoints, objects)

    def pick(t: dict, idx: np.ndarray) -> dict:
        return {o: {k: v[idx] for k, v in d.items()} for o, d in t.items()}

    sets = {"heldout": (lat[held], pick(targets, held))} if len(held) else {}
    if other is not None and other.state is not None:
        zo = frozen.encode(other.images, other.masks, other.cameras)
        zo = zo.reshape(len(zo), m, -1)
        sets["other"] = (zo, probe_targets(other.spec.env, other.state, other.keypoints, objects))
    out: dict[str, float] = {}
    for name, (z_test, t_test) in sets.items():
        pr = probe_report(lat[fit_idx], pick(targets, fit_idx), z_test, t_test, objects)
        out |= {f"{name}_{k}": v for k, v in (pr | summarise_probes(pr)).items()}
    return out
