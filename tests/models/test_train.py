"""Every Table 1 row learns on the tiny dataset; bad combinations fail with one clear line."""

from pathlib import Path

import numpy as np
import pytest
import torch

from nerfrl.models import build_model, validate
from nerfrl.models.data import Dataset, split, to_batch
from tests.conftest import CONVNET, tiny

# NeRF rows see foreground rays only (colour and density are learnt within a few dozen steps);
# contrastive rows need more than 3 moments per batch to have negatives to tell apart. The
# paper's ResNet-18 learns in the comp.+image row; the other image rows use the cheaper CNN.
NERF = {"fg_fraction": 1.0, "dilate": 0, "rays": 32}
ROWS = [
    ("field", "comp-nerf", 1e-3, NERF, 3),  # NeRF-RL comp.+field
    ("image", "comp-nerf", 1e-3, NERF, 3),  # NeRF-RL comp.+image
    ("image", "global-nerf", 1e-3, {**NERF, **CONVNET}, 3),  # NeRF-RL global+image
    ("image", "comp-conv", 3e-3, CONVNET, 3),  # Conv. Autoencoder, c
    ("image", "global-conv", 3e-3, CONVNET, 3),  # Conv. Autoencoder, g
    ("image", "curl", 3e-4, CONVNET, 6),  # CURL
    ("field", "multi-curl", 1e-3, {}, 6),  # Multi-CURL
]


@pytest.mark.parametrize(("encoder", "decoder", "lr", "kw", "n"), ROWS)
def test_a_few_dozen_steps_lower_the_loss(
    dataset: Dataset, encoder: str, decoder: str, lr: float, kw: dict, n: int
) -> None:
    torch.manual_seed(0)
    model = build_model(tiny(encoder=encoder, decoder=decoder, **kw), dataset.spec)
    batch = to_batch(dataset, list(range(0, 6, 6 // n)))
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)

    def fixed_loss() -> float:
        torch.manual_seed(1)  # the same rays / crops / view split before and after
        with torch.no_grad():
            return float(model.loss(batch)[0])

    before = fixed_loss()
    for _ in range(32):
        loss, _ = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        model.decoder.after_step(model.encoder)
    after = fixed_loss()
    print(f"{encoder}+{decoder}: {before:.4f} -> {after:.4f}")
    assert after < 0.8 * before


@pytest.mark.parametrize(
    ("encoder", "decoder", "message"),
    [
        ("image", "nope", "valid decoders: comp-nerf, global-nerf"),
        ("nope", "comp-nerf", "valid encoders: image, field"),
        ("field", "curl", "cannot train encoder 'field'; valid: image"),
    ],
)
def test_invalid_combinations_raise_one_clear_line(encoder: str, decoder: str, message: str):
    with pytest.raises(ValueError, match=message) as err:
        validate(encoder, decoder)
    assert "\n" not in str(err.value)


def test_split_keeps_episodes_on_one_side() -> None:
    episode = np.repeat(np.arange(20), 5)
    train, val = split(episode, 0.2, seed=3)
    assert len(train) + len(val) == 100 and len(np.intersect1d(train, val)) == 0
    assert not set(episode[train]) & set(episode[val])
    assert len(set(episode[val])) == 4
    again = split(episode, 0.2, seed=3)
    assert np.array_equal(again[1], val)
    assert not np.array_equal(split(episode, 0.2, seed=4)[1], val)


def test_weight_average_follows_the_weights_with_a_ramped_decay() -> None:
    from nerfrl.models.schedule import WeightAverage

    net = torch.nn.Linear(2, 1)
    assert WeightAverage(net, 0.0).model is net  # no average: the model itself
    avg = WeightAverage(net, 0.9)
    with torch.no_grad():
        net.weight.fill_(1.0)
        avg.model.weight.fill_(0.0)
    avg.update(net)  # first update: decay 1 - 1 / 1 = 0, a copy
    assert torch.allclose(avg.model.weight, net.weight)
    with torch.no_grad():
        net.weight.fill_(3.0)
    avg.update(net)  # second: the mean of both
    assert torch.allclose(avg.model.weight, torch.full((1, 2), 2.0))
    for _ in range(200):
        avg.update(net)
    assert torch.allclose(avg.model.weight, net.weight, atol=1e-6)
    assert not avg.model.weight.requires_grad and net.weight.requires_grad


def test_learning_rate_warms_up_then_decays_to_its_final_fraction() -> None:
    from nerfrl.models.schedule import lr_at

    cfg = tiny(lr=1e-3, warmup=10, lr_final=0.1)
    assert lr_at(cfg, 0, 0.0) == pytest.approx(1e-4)  # step 1 of 10 warm-up steps
    assert lr_at(cfg, 9, 0.0) == pytest.approx(1e-3)
    assert lr_at(cfg, 500, 0.5) == pytest.approx(1e-3 * 0.1**0.5)
    assert lr_at(cfg, 1000, 1.0) == pytest.approx(1e-4) == lr_at(cfg, 2000, 1.7)
    assert lr_at(tiny(lr=1e-3), 500, 0.5) == pytest.approx(1e-3)  # lr_final 1: constant


def test_pretrain_writes_its_curves_and_reconstructions_for_tensorboard(chain: dict) -> None:
    """Loss terms, learning rate and every report's numbers as scalars, each kept epoch's
    reconstruction grid as an image, in the artifact's event folder."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from nerfrl.models.board import EVENTS
    from nerfrl.store import Store

    folder = Store(Path(chain["store"])).get(chain["pretrain"]).path / EVENTS
    acc = EventAccumulator(str(folder), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    tags = acc.Tags()
    assert {"train/loss", "train/lr", "train/steps_per_s"} <= set(tags["scalars"])
    assert {"report/psnr_region", "report/psnr_region_gain"} <= set(tags["scalars"])
    assert tags["images"] == ["reconstructions/epoch_0001"]
    reports = [e.value for e in acc.Scalars("report/psnr_region")]
    assert len(reports) == 2 and all(np.isfinite(reports))  # the untrained and epoch 1 reports
