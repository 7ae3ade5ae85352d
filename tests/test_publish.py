"""Publishing a study: curve files of gone stores pooled with this store's runs into the same
tables the older scripts wrote, and the data files of the representation, mask-perturbation
and shape-split tables."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from nerfrl.cli import main
from nerfrl.experiment import tables
from nerfrl.experiment.plan import expand
from nerfrl.experiment.spec import Experiment

FIXTURES = Path(__file__).parent / "fixtures" / "curves"
MUG = {
    "name": "mug-fixture",
    "preset": "cpu",
    "envs": ["mug"],
    "methods": ["conv-c", "keypoints"],
    "seeds": [0, 1, 2, 3],
    "compare": {"at_steps": [61440, 122880]},
}


def _file(tmp_path: Path, raw: dict, curves: str) -> Path:
    lines = [f"{k} = {v!r}".replace("'", '"') for k, v in raw.items() if not isinstance(v, dict)]
    lines += ["[compare]", f"at_steps = {raw['compare']['at_steps']}", "[publish]"]
    lines += [f'out = "{tmp_path / "out"}"', f'curves = ["{curves}"]']
    path = tmp_path / "study.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_publish_rebuilds_the_table_the_old_scripts_wrote_from_curve_files(tmp_path: Path) -> None:
    """Rows of the mug study's committed curve files; summary-0415c38.md is what the study
    scripts of commit 0415c38 (pool_runs.py) wrote from the same files."""
    path = _file(tmp_path, MUG, str(FIXTURES / "mug-*.csv"))
    store = tmp_path / "store"
    store.mkdir()
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "publish", str(path)]) == 0
    out = tmp_path / "out"
    assert (out / "summary.md").read_text() == (FIXTURES / "summary-0415c38.md").read_text()
    table = (out / "table.md").read_text().splitlines()
    assert table[2].startswith("| Conv. Autoencoder, c, width 8 | 4 | - | - | 0.20 [0.00, 0.27]")
    assert (out / "curves_mug.png").stat().st_size > 0
    assert not (out / "runs").exists()  # the store holds no compare of the plan: no curve file
    # publishing again is a fixed point
    before = {p.name: p.read_bytes() for p in out.glob("*.md")}
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "publish", str(path)]) == 0
    assert {p.name: p.read_bytes() for p in out.glob("*.md")} == before


def test_publish_with_nothing_to_pool_is_one_clear_error(tmp_path: Path) -> None:
    path = _file(tmp_path, MUG, str(tmp_path / "none-*.csv"))
    store = tmp_path / "store"
    store.mkdir()
    e = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(e):
        assert main(["--store", str(store), "publish", str(path)]) == 2
    assert "nothing to publish" in e.getvalue() and "Traceback" not in e.getvalue()


def test_pooled_data_files_keep_earlier_rows_and_replace_measured_ones(tmp_path: Path) -> None:
    path = tmp_path / "mask-perturbation.csv"
    old = [
        {"method": "A", "seed": 0, "level": "none", "success": 0.5, "ppo": "", "eval": ""},
        {"method": "A", "seed": 1, "level": "none", "success": 1.0, "ppo": "", "eval": ""},
    ]
    tables.write_csv(path, old, tables.MASKS)
    new = [{"method": "A", "seed": 1, "level": "none", "success": 0.0, "ppo": "p", "eval": "e"}]
    rows = tables.pooled(path, new, tables.MASKS, ("method", "seed", "level"))
    assert [(r["seed"], r["success"], r["ppo"]) for r in rows] == [
        ("0", "0.5", ""),
        ("1", "0.0", "p"),
    ]
    assert tables.read_csv(path, tables.MASKS) == rows
    assert tables.mask_md(rows).splitlines()[2] == "| A | 0 1 | 0.25 (0.50, 0.00) | – | – |"
    with pytest.raises(ValueError, match="columns"):
        tables.read_csv(path, tables.SPLITS)


def test_shape_split_table_gives_each_split_and_the_drop(tmp_path: Path) -> None:
    rows = [
        {"method": "M", "seed": str(s), "shapes": split, "checkpoint": "best", "success": str(v)}
        for s, (a, b) in enumerate([(1.0, 0.5), (0.9, 0.6), (0.8, 0.2)])
        for split, v in (("train", a), ("test", b))
    ]
    curve = {"method": "M", "seed": "0", "shapes": "test", "checkpoint": "curve", "step": "64"}
    line = tables.splits_md([*rows, {**curve, "success": "0.0"}], resamples=200).splitlines()[2]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[:2] == ["M", "0 1 2"]
    assert cells[2].startswith("0.90 [") and cells[3].startswith("0.43 [")  # IQM of 3 = mean
    assert cells[4].startswith("0.47 [")  # drops 0.5, 0.3, 0.6


def test_split_curves_pair_each_method_s_training_curve_with_its_split_evaluations() -> None:
    import numpy as np

    from nerfrl.stages.compare import Run

    runs = [Run("door", m, 0, np.array([0, 64, 128]), np.array([0.0, 0.5, 1.0])) for m in "MN"]
    rows = [
        {"method": "M", "seed": "0", "shapes": "test", "checkpoint": c, "step": st, "success": v}
        for c, st, v in (("curve", "128", "0.25"), ("curve", "64", "0.5"), ("best", "128", "1"))
    ]
    curves = tables.split_curves(runs, rows)
    assert list(curves) == ["M"]  # N has no curve evaluations
    steps, success = curves["M"]["test shapes"][0]
    assert steps.tolist() == [64, 128] and success.tolist() == [0.5, 0.25]
    assert curves["M"]["training-time (train shapes)"][0][1].tolist() == [0.0, 0.5, 1.0]


def test_the_published_studies_name_their_data_files() -> None:
    """Each cpu study publishes where its committed curve files are, and they exist."""
    root = Path(__file__).resolve().parents[1]
    for name in ("cpu-door", "cpu-door-61k", "cpu-mug", "cpu-push"):
        exp = Experiment.load(root / "experiments" / f"{name}.toml")
        assert exp.publish_out and exp.curves
        out = root / exp.publish_out
        assert list((out / "runs").glob("*.csv")) and (out / "representation.csv").exists()
        assert expand(exp).compares


def test_representation_rows_render_and_join_the_summary(tmp_path: Path) -> None:
    row = dict.fromkeys(tables.REPRESENTATION, "")
    row |= {
        "encoder": "NeRF-RL comp.+image",
        "steps": "3000",
        "psnr": "22.3 (18.1)",
        "gain": "+4.2",
        "probes": "0.70 / 0.54 / 0.73",
    }
    md = tables.representation_md([row])
    assert md.startswith(tables.REPRESENTATION_HEADER)
    assert "| NeRF-RL comp.+image | 3000 |  |  | 22.3 (18.1) | +4.2 |" in md
    summary = tmp_path / "summary.csv"
    summary.write_text(
        "env,method,seeds,auc,iqm_100,iqm_100_low,iqm_100_high\n"
        "door,NeRF-RL comp.+image (standardised),0 1,0.5,0.9,0.8,1.0\n"
        "door,Keypoints,0 1,0.25,nan,nan,nan\n"
    )
    lines = tables.joined_md(summary, [row], [100]).splitlines()
    assert lines[2] == "| NeRF-RL comp.+image | 2 | +4.2 dB | 0.70 | 0.90 [0.80, 1.00] | 0.50 |"
    assert lines[3] == "| Keypoints | 2 | - | - | - | 0.25 |"


def test_the_report_table_puts_each_encoder_s_train_and_test_shapes_side_by_side() -> None:
    base = {"encoder": "E", "checkpoint": "best", "psnr": "23.0 (17.0)", "full_psnr": "26.0"}
    rows = [
        {**base, "shapes": "train", "gain": "+6.0", "iou": "0.43", "probes": "0.70"},
        {**base, "shapes": "test", "gain": "+5.5", "iou": "0.48", "probes": "0.61"},
    ]
    line = tables.report_md(rows).splitlines()[2]
    assert line == (
        "| E | best | 23.0 (17.0) / 23.0 (17.0) | +6.0 / +5.5 | 0.43 / 0.48 | 0.70 / 0.61 |"
    )


def test_a_curve_file_listed_later_replaces_the_runs_of_one_listed_before(tmp_path: Path) -> None:
    """A study pools a longer run's file after the older study's (`curves` in its order, not by
    name): the later one's run of the same method and seed is the one published."""
    header = "env,method,seed,step,success\n"
    short, long = tmp_path / "b-short.csv", tmp_path / "a-long.csv"
    short.write_text(header + "mug,Keypoints,0,0,0.0\nmug,Keypoints,0,61440,0.5\n")
    long.write_text(header + "".join(f"mug,Keypoints,0,{s},0.9\n" for s in (0, 61440, 122880)))
    path = _file(tmp_path, {**MUG, "methods": ["keypoints"]}, f'{short}", "{long}')
    store = tmp_path / "store"
    store.mkdir()
    with redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()) as e:
        assert main(["--store", str(store), "publish", str(path)]) == 0
    assert f"{long} replaces mug / Keypoints / seed 0" in e.getvalue()
    runs = (tmp_path / "out" / "runs.csv").read_text()
    assert "122880" in runs and "0.5" not in runs
