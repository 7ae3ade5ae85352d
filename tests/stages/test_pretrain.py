"""The pretrain stage core: artifact layout, checkpoint index, metrics, fast import."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfrl.stages import pretrain
from tests.conftest import CONVNET, tiny


@pytest.fixture(scope="module", autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)  # shared test machine: no OpenMP spin contention


def test_pretrain_writes_checkpoints_curves_grids_and_metrics(data_dir: Path, tmp_path: Path):
    cfg = tiny(encoder="field", decoder="comp-nerf", epochs=3, checkpoints=(1, 2, 30))
    metrics = pretrain.run(cfg, {"data": data_dir}, tmp_path)
    index = json.loads((tmp_path / "checkpoints" / "index.json").read_text())
    assert index["epochs"] == [1, 2, 3] and index["last"] == 3 and index["metric"] == "psnr_region"
    best = max(index["epochs"], key=lambda e: index["values"][str(e)]["psnr_region"])
    assert index["best"] == best
    for e in (1, 2, 3):
        assert (tmp_path / "checkpoints" / f"epoch_{e:04d}.pt").is_file()
        assert (tmp_path / "grids" / f"epoch_{e:04d}.png").is_file()
    rows = list(csv.DictReader(open(tmp_path / "loss.csv")))
    train_samples = metrics["train_samples"]
    assert len(rows) == metrics["steps"] == 3 * -(-train_samples // cfg.batch)
    assert (tmp_path / "loss.png").is_file() and (tmp_path / "loss.json").is_file()
    assert metrics["val_samples"] > 0 and 5.0 < metrics["psnr_region"] < 60.0
    for key in ("mean_psnr_region", "black_psnr_full", "psnr_region_gain", "knn_r2_mean",
                "untrained_psnr_region", "untrained_knn_r2_mean", "train_minutes"):
        assert np.isfinite(metrics[key]), key
    assert json.loads((tmp_path / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    rows = json.loads((tmp_path / "report.json").read_text())
    assert [r["epoch"] for r in rows] == [0, 1, 2, 3] and (tmp_path / "quality.png").is_file()


def test_zero_epochs_keep_the_untrained_encoder(data_dir: Path, tmp_path: Path) -> None:
    metrics = pretrain.run(tiny(encoder="image", epochs=0), {"data": data_dir}, tmp_path)
    index = json.loads((tmp_path / "checkpoints" / "index.json").read_text())
    assert index["epochs"] == [0] and index["best"] == index["last"] == 0
    assert metrics["steps"] == 0 and metrics["psnr_region"] == metrics["untrained_psnr_region"]
    assert (tmp_path / "checkpoints" / "epoch_0000.pt").is_file()


def test_report_every_adds_curve_points(data_dir: Path, tmp_path: Path) -> None:
    cfg = tiny(encoder="image", epochs=2, checkpoints=(2,), report_every=1, batch=2, **CONVNET)
    metrics = pretrain.run(cfg, {"data": data_dir}, tmp_path)
    rows = json.loads((tmp_path / "report.json").read_text())
    assert [r["step"] for r in rows] == list(range(metrics["steps"] + 1))
    minutes = [r["train_minutes"] for r in rows]
    assert minutes == sorted(minutes)


def test_contrastive_pretrain_marks_best_by_validation_loss(data_dir: Path, tmp_path: Path):
    cfg = tiny(encoder="field", decoder="multi-curl", epochs=2, checkpoints=(1,), batch=4)
    metrics = pretrain.run(cfg, {"data": data_dir}, tmp_path)
    index = json.loads((tmp_path / "checkpoints" / "index.json").read_text())
    assert index["metric"] == "val_infonce" and index["epochs"] == [1, 2]
    assert "val_infonce" in metrics and metrics["steps"] == 2


def test_unknown_decoder_fails_before_writing(data_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid decoders"):
        pretrain.run(tiny(decoder="gan"), {"data": data_dir}, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_unknown_norm_fails_before_writing(data_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid: batch, group, none"):
        pretrain.run(tiny(norm="layer"), {"data": data_dir}, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_stage_modules_do_not_import_torch_at_import_time() -> None:
    code = ("import sys, nerfrl.stages.pretrain, nerfrl.stages.freeze, nerfrl.stages.render; "
            "print('torch' in sys.modules)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert pretrain.INPUTS == {"data": "collect"} and pretrain.VERSION == 9
    assert set(pretrain.PRESETS) == {"tiny", "cpu", "paper"}
    assert all(hasattr(pretrain.Config, k) for k in pretrain.SUMMARY)


def test_door_parts_presets_are_doors_but_for_the_cpu_batch() -> None:
    """door-parts is door's scene with the handle split off: every preset trains it as door's,
    except that `cpu` takes 8 scenes a step (three objects' steps cost 1.6x two's)."""
    from dataclasses import replace

    from nerfrl.stages import load

    stage = load("pretrain")
    for preset in ("tiny", "paper"):
        assert stage.make_config(preset, env="door-parts") == stage.make_config(preset, env="door")
    door, parts = stage.make_config("cpu", env="door"), stage.make_config("cpu", env="door-parts")
    assert (door.batch, parts.batch) == (12, 8) and parts == replace(door, batch=8)
    assert parts.field == "triplane" and parts.pose


def test_version_2_artifacts_still_load(data_dir: Path, tmp_path: Path) -> None:
    """A config.json written before the model options of version 3 loads as the model it was."""
    from nerfrl.models.train import OLDER_DEFAULTS, load_checkpoint

    pretrain.run(tiny(encoder="image", epochs=1, norm="batch"), {"data": data_dir}, tmp_path)
    cfg = json.loads((tmp_path / "config.json").read_text())
    old = {k: v for k, v in cfg.items() if k not in OLDER_DEFAULTS or k == "norm"}
    (tmp_path / "config.json").write_text(json.dumps(old))
    model, _, epoch = load_checkpoint(tmp_path, "last")
    assert epoch == 1 and model.decoder.field.lat.out_features == cfg["width"]
    assert type(model.encoder.cnn).__name__ == "ResNet18" and model.encoder.pool == "mean"
    assert model.encoder.merge == "mean"


def test_posed_artifacts_before_version_9_load_with_the_frame_they_trained_in(
    data_dir: Path, tmp_path: Path
) -> None:
    """A posed config.json without `pose_frame` (version 6-8) reads its frame as it was trained."""
    from nerfrl.models.train import load_checkpoint

    pretrain.run(tiny(encoder="image", epochs=1, pose=True), {"data": data_dir}, tmp_path)
    assert load_checkpoint(tmp_path, "last")[0].decoder.field.stretch
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg.pop("pose_frame") == "box"
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    assert not load_checkpoint(tmp_path, "last")[0].decoder.field.stretch
