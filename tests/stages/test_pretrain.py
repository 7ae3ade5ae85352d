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
    for key in (
        "mean_psnr_region",
        "black_psnr_full",
        "psnr_region_gain",
        "knn_r2_mean",
        "untrained_psnr_region",
        "untrained_knn_r2_mean",
        "train_minutes",
    ):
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
    rows = json.loads((tmp_path / "report.json").read_text())
    for row in rows:  # the report's contrastive score: top-1 among the batch, beside chance
        assert 0.0 <= row["val_accuracy"] <= 1.0 and 0.0 < row["val_chance"] <= 0.5


def test_unknown_decoder_fails_before_writing(data_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid decoders"):
        pretrain.run(tiny(decoder="gan"), {"data": data_dir}, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_unknown_norm_fails_before_writing(data_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="valid: batch, group, none"):
        pretrain.run(tiny(norm="layer"), {"data": data_dir}, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_stage_modules_do_not_import_torch_at_import_time() -> None:
    code = (
        "import sys, nerfrl.stages.pretrain, nerfrl.stages.freeze, nerfrl.stages.render; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_door_parts_presets_are_doors_but_for_the_cpu_batch() -> None:
    """door-parts is door's scene with the handle split off: every preset trains it as door's,
    except that `cpu` takes fewer scenes a step (three objects make a step dearer than two)."""
    from dataclasses import replace

    from nerfrl.stages import load

    stage = load("pretrain")
    for preset in ("tiny", "paper"):
        assert stage.make_config(preset, env="door-parts") == stage.make_config(preset, env="door")
    door, parts = stage.make_config("cpu", env="door"), stage.make_config("cpu", env="door-parts")
    assert parts.batch < door.batch and parts == replace(door, batch=parts.batch)


def test_artifact_ids_stay_what_earlier_releases_built() -> None:
    """The Config's fields are declared in groups (models.config), but an id still hashes one
    flat set of names and values: an artifact built before keeps its id."""
    from nerfrl.stages import load, split_params
    from nerfrl.store import artifact_id

    stage = load("pretrain")

    def id_of(preset: str | None, env: str | None) -> str:
        params = split_params(stage.resolve(preset, env, [("flag", {})]).cfg)[0]
        return artifact_id("pretrain", stage.version, params, {"data": "x"})

    assert id_of(None, None) == "9ea93cfeb15dda049a46a38e93860eeff0fd7df243c4303912e9f208d6b014e5"
    assert (
        id_of("cpu", "door") == "702c985fbdbe792b8ff45c2beb19f5bbb6e8b6242c97c85ed60ebe3946725fcd"
    )


def test_the_config_groups_are_one_flat_set_of_fields() -> None:
    """Each group's fields, checks and docs live beside its component; the stage's Config is
    their union, so every field stays a flag and a key of its own."""
    from dataclasses import fields

    from nerfrl.flags import field_docs
    from nerfrl.models.config import OptimConfig, ReportConfig
    from nerfrl.models.decoders.config import DecoderConfig, SamplingConfig
    from nerfrl.models.encoders.config import EncoderConfig

    names = [f.name for f in fields(pretrain.Config)]
    groups = (EncoderConfig, DecoderConfig, SamplingConfig, OptimConfig, ReportConfig)
    grouped = [f.name for g in groups for f in fields(g)]
    assert names[: len(grouped)] == grouped and len(set(names)) == len(names)
    assert set(field_docs(pretrain.Config)) == set(names)
    with pytest.raises(ValueError, match="rays = 0 is invalid"):
        SamplingConfig(rays=0)
    with pytest.raises(ValueError, match="pretrain: val_samples = 0 is invalid"):
        pretrain.Config(val_samples=0)


def _spin() -> subprocess.Popen:
    """A process that keeps one core busy (what a second run beside this one does)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def test_a_step_budget_gives_the_same_weights_on_a_quiet_and_a_busy_machine(
    data_dir: Path, tmp_path: Path
) -> None:
    """The budget is steps, and nothing the clock says shapes the weights: the same config
    trained once alone and once beside a busy core gives identical checkpoints and reports."""
    cfg = tiny(
        encoder="image",
        epochs=4,
        steps=5,
        checkpoints=(1, 2),
        batch=2,
        warmup=2,
        lr_final=0.1,
        ema=0.5,
        report_every=2,
        **CONVNET,
    )
    metrics = pretrain.run(cfg, {"data": data_dir}, tmp_path / "quiet")
    busy = _spin()
    try:
        pretrain.run(cfg, {"data": data_dir}, tmp_path / "busy")
    finally:
        busy.kill()
    assert metrics["steps"] == 5  # stopped inside epoch 3 of 4 (2 steps an epoch)
    quiet_idx, busy_idx = (
        json.loads((tmp_path / d / "checkpoints" / "index.json").read_text())
        for d in ("quiet", "busy")
    )
    assert quiet_idx["epochs"] == busy_idx["epochs"] == [1, 2, 3]
    for e in quiet_idx["epochs"]:
        a, b = (
            torch.load(tmp_path / d / "checkpoints" / f"epoch_{e:04d}.pt")["model"]
            for d in ("quiet", "busy")
        )
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def untimed(d: str) -> list[dict]:
        rows = json.loads((tmp_path / d / "report.json").read_text())
        return [{k: v for k, v in r.items() if k != "train_minutes"} for r in rows]

    assert untimed("quiet") == untimed("busy")
    assert [r["step"] for r in untimed("quiet")] == [0, 2, 4, 5]  # epoch ends reuse the report


def test_max_minutes_fails_the_run_without_changing_what_it_computes(
    data_dir: Path, tmp_path: Path
) -> None:
    """The time guard is not part of the id and aborts rather than keeping a shorter run."""
    from nerfrl.models.train import TrainingTimeout
    from nerfrl.stages import split_params

    cfg = tiny(encoder="image", epochs=2, max_minutes=1e-9, **CONVNET)
    assert split_params(cfg)[0] == split_params(tiny(encoder="image", epochs=2, **CONVNET))[0]
    with pytest.raises(TrainingTimeout, match="max-minutes"):
        pretrain.run(cfg, {"data": data_dir}, tmp_path)


def test_the_learning_rate_schedule_ends_at_the_step_budget() -> None:
    from types import SimpleNamespace

    from nerfrl.models.schedule import lr_at, planned_steps

    assert planned_steps(6, 100, 0) == 600 and planned_steps(6, 100, 250) == 250
    assert planned_steps(2, 100, 1000) == 200
    cfg = SimpleNamespace(lr=1e-3, warmup=0, lr_final=0.1)
    total = planned_steps(6, 100, 250)
    assert lr_at(cfg, 0, 0 / total) == pytest.approx(1e-3)
    assert lr_at(cfg, 250, 250 / total) == pytest.approx(1e-4)
