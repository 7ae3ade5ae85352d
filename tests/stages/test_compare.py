import csv
import json
from pathlib import Path

import numpy as np
import pytest

from nerfrl.rl.policy import PolicyInfo
from nerfrl.stages import compare

STEPS = [0, 100, 200]
CURVES = {  # method -> per-seed success at STEPS
    "NeRF-RL comp.+image": [[0.0, 0.5, 0.9], [0.1, 0.6, 1.0], [0.0, 0.4, 0.8]],
    "Keypoints": [[0.0, 0.2, 0.4], [0.0, 0.4, 0.6]],
}


def _fake_runs_one_single_shape(root: Path) -> dict[str, Path]:
    """_fake_runs with the first keypoint run on push's single-shape variant."""
    inputs = _fake_runs(root)
    meta = json.loads((inputs["runs.3"] / "ppo.json").read_text())
    meta["config"] |= {"single_shape": True}
    (inputs["runs.3"] / "ppo.json").write_text(json.dumps(meta))
    return inputs


def _fake_runs(root: Path) -> dict[str, Path]:
    inputs, i = {}, 0
    for method, runs in CURVES.items():
        for seed, success in enumerate(runs):
            d = root / f"run{i}"
            d.mkdir()
            PolicyInfo({"env": "push", "seed": seed}, method, None, 8, {}).write(d)
            (d / "curve.json").write_text(
                json.dumps(
                    [
                        {
                            "step": s,
                            "success_rate": v,
                            "mean_return": v,
                            "episodes": 0,
                            "eval_episodes": 30,
                        }
                        for s, v in zip(STEPS, success, strict=True)
                    ]
                )
            )
            inputs[f"runs.{i}"] = d
            i += 1
    return inputs


def test_compare_draws_mean_and_band(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    m = compare.run(compare.Config(resamples=300), _fake_runs(tmp_path), out)
    assert m == {
        "runs": 5,
        "methods": 2,
        "best_method": "NeRF-RL comp.+image",
        "best_iqm_final": pytest.approx(0.9),
    }
    for ext in ("png", "svg", "pdf"):
        assert (out / f"curves_push.{ext}").stat().st_size > 1000
    rows = list(csv.DictReader((out / "curves.csv").open()))
    nerf = [r for r in rows if r["method"] == "NeRF-RL comp.+image"]
    v = np.array(CURVES["NeRF-RL comp.+image"])
    half = 0.994458 * v.std(axis=0, ddof=1) / np.sqrt(3)
    np.testing.assert_allclose([float(r["mean"]) for r in nerf], v.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose([float(r["high"]) for r in nerf], v.mean(axis=0) + half, atol=1e-6)
    np.testing.assert_allclose([float(r["low"]) for r in nerf], v.mean(axis=0) - half, atol=1e-6)
    summary = {r["method"]: r for r in csv.DictReader((out / "summary.csv").open())}
    kp = summary["Keypoints"]
    assert float(kp["final_success"]) == pytest.approx(0.5)
    assert float(kp["auc"]) == pytest.approx(np.mean([40 / 200, 70 / 200]))  # trapezoid / span
    assert float(kp["iqm_low"]) <= float(kp["iqm_final"]) <= float(kp["iqm_high"])
    assert summary["NeRF-RL comp.+image"]["seeds"] == "0 1 2"
    assert "| push | Keypoints | 2 | 200 | 0.500" in (out / "summary.md").read_text()
    assert kp["common_step"] == "200" and kp["iqm_common"] == kp["iqm_final"]


def test_untrained_and_standardised_runs_are_their_own_methods_and_compared_at_equal_steps(
    tmp_path: Path,
) -> None:
    from nerfrl.models.records import EncoderInfo

    inputs = {}
    for i, (epochs, normalize, steps) in enumerate(
        [(6, True, 300), (6, True, 300), (0, True, 120), (6, False, 120)]
    ):
        d, enc = tmp_path / f"run{i}", tmp_path / f"enc{i}"
        d.mkdir()
        enc.mkdir()
        EncoderInfo(encoder="image", spec={}, decoder="comp-nerf", config={"epochs": epochs}).write(
            enc
        )
        PolicyInfo(
            {"env": "door", "seed": i, "normalize": normalize}, "NeRF-RL comp.+image", {}, 8, {}
        ).write(d)
        grid = np.linspace(0, steps, 5)
        (d / "curve.json").write_text(
            json.dumps(
                [
                    {
                        "step": s,
                        "success_rate": s / 300,
                        "mean_return": 0,
                        "episodes": 0,
                        "eval_episodes": 30,
                    }
                    for s in grid
                ]
            )
        )
        inputs |= {f"runs.{i}": d, f"runs.{i}.encoder": enc}
    out = tmp_path / "out"
    out.mkdir()
    compare.run(compare.Config(resamples=50), inputs, out)
    rows = {r["method"]: r for r in csv.DictReader((out / "summary.csv").open())}
    assert list(rows) == [
        "NeRF-RL comp.+image",
        "NeRF-RL comp.+image (standardised)",
        "NeRF-RL comp.+image, untrained (standardised)",
    ]
    std = rows["NeRF-RL comp.+image (standardised)"]
    assert std["runs"] == "2" and std["final_step"] == "300" and std["common_step"] == "120"
    assert float(std["iqm_common"]) == pytest.approx(0.4)  # 120 / 300, at the steps all ran


def test_single_shape_runs_get_their_own_figure(tmp_path: Path) -> None:
    inputs = _fake_runs_one_single_shape(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    compare.run(compare.Config(resamples=50), inputs, out)
    rows = csv.DictReader((out / "summary.csv").open())
    summary = [(r["env"], r["method"], r["runs"]) for r in rows]
    assert ("push-single", "Keypoints", "1") in summary and ("push", "Keypoints", "1") in summary
    assert (out / "curves_push-single.png").exists() and (out / "curves_push.png").exists()
    assert compare.env_variant({"env": "door", "state": "pose"}) == "door-single"


def test_runs_on_different_eval_steps_are_interpolated() -> None:
    a = compare.Run("push", "x", 0, np.array([0.0, 100, 200]), np.array([0.0, 0.5, 1.0]))
    b = compare.Run("push", "x", 1, np.array([0.0, 50, 150]), np.array([0.0, 0.5, 1.0]))
    grid, success = compare.align([a, b])
    np.testing.assert_array_equal(grid, [0, 50, 100, 150])
    np.testing.assert_allclose(success, [[0, 0.25, 0.5, 0.75], [0, 0.5, 0.75, 1.0]])
    with pytest.raises(ValueError, match="at least one ppo run"):  # lineage slots are not runs
        compare.load_runs({"runs.0.encoder": Path(".")})


def test_one_encoder_frozen_at_several_epochs_gives_a_curve_per_epoch(tmp_path: Path) -> None:
    from nerfrl.models.records import EncoderInfo

    inputs = {}
    for i, (checkpoint, seed) in enumerate([(1, 0), (3, 0), (1, 1), (3, 1)]):
        d, enc = tmp_path / f"run{i}", tmp_path / f"enc{i}"
        d.mkdir()
        enc.mkdir()
        EncoderInfo(
            encoder="image",
            spec={},
            decoder="comp-nerf",
            checkpoint=checkpoint,
            config={"epochs": 6},
        ).write(enc)
        PolicyInfo({"env": "door", "seed": seed}, "NeRF-RL comp.+image", {}, 8, {}).write(d)
        (d / "curve.json").write_text(
            json.dumps(
                [
                    {
                        "step": s,
                        "success_rate": checkpoint * s / 1000,
                        "mean_return": 0,
                        "episodes": 0,
                        "eval_episodes": 30,
                    }
                    for s in (0, 100)
                ]
            )
        )
        inputs |= {f"runs.{i}": d, f"runs.{i}.encoder": enc}
    assert [r.method for r in compare.load_runs(inputs)] == [
        "NeRF-RL comp.+image, epoch 1",
        "NeRF-RL comp.+image, epoch 3",
    ] * 2
    out = tmp_path / "out"
    out.mkdir()
    compare.run(compare.Config(resamples=50), inputs, out)
    rows = {r["method"]: r for r in csv.DictReader((out / "summary.csv").open())}
    assert float(rows["NeRF-RL comp.+image, epoch 3"]["final_success"]) == pytest.approx(0.3)
    assert rows["NeRF-RL comp.+image, epoch 1"]["seeds"] == "0 1"
    # one epoch only: the plain method name, as before
    one = {k: v for k, v in inputs.items() if k.split(".")[1] in ("0", "2")}
    assert {r.method for r in compare.load_runs(one)} == {"NeRF-RL comp.+image"}


def test_curve_files_pool_runs_of_several_compares_into_the_same_tables(tmp_path: Path) -> None:
    inputs, whole, a, b = _fake_runs(tmp_path), tmp_path / "whole", tmp_path / "a", tmp_path / "b"
    for d in (whole, a, b):
        d.mkdir()
    cfg = compare.Config(resamples=300, at_steps=(100, 150, 400))
    compare.run(cfg, inputs, whole)
    compare.run(cfg, {k: v for k, v in inputs.items() if k in ("runs.0", "runs.3")}, a)
    compare.run(cfg, {k: v for k, v in inputs.items() if k not in ("runs.0", "runs.3")}, b)
    runs, notes = compare.pool([a / "runs.csv", b / "runs.csv", a / "runs.csv"])  # a twice
    assert sorted((r.method, r.seed) for r in runs) == sorted(
        (m, s) for m, seeds in CURVES.items() for s in range(len(seeds))
    )
    assert len(notes) == 2 and all(n.startswith(str(a / "runs.csv")) for n in notes)
    assert {r.lineage[0] for r in runs} == {Path(p).name for p in inputs.values()}  # ppo ids
    pooled = tmp_path / "pooled"
    pooled.mkdir()
    compare.summarise(cfg, runs, pooled)
    assert (pooled / "summary.csv").read_text() == (whole / "summary.csv").read_text()
    row = next(csv.DictReader((whole / "summary.csv").open()))
    nerf = np.array(CURVES["NeRF-RL comp.+image"])
    assert float(row["iqm_100"]) == pytest.approx(nerf[:, 1].mean())  # IQM of 3 = their mean
    assert float(row["iqm_150"]) == pytest.approx(nerf[:, 1:].mean())  # interpolated
    assert row["iqm_400"] == "nan"  # past every run's end
    assert "IQM at 150 |" in (whole / "summary.md").read_text()
    (tmp_path / "bad.csv").write_text("env,step\ndoor,0\n")
    with pytest.raises(ValueError, match="not a curve file"):
        compare.read_runs(tmp_path / "bad.csv")


def test_a_curve_file_without_lineage_reads_as_runs_with_empty_ids(tmp_path: Path) -> None:
    """Curve files written before the lineage columns (compare v5) still pool."""
    old = tmp_path / "old.csv"
    old.write_text(
        "env,method,seed,step,success\ndoor,Keypoints,0,0,0.0\ndoor,Keypoints,0,50,0.5\n"
    )
    (run,) = compare.read_runs(old)
    assert run.lineage == ("", "", "", "") and list(run.success) == [0.0, 0.5]
    compare.write_runs(tmp_path / "new.csv", [run])
    assert (tmp_path / "new.csv").read_text().splitlines()[0] == ",".join(
        compare.RUN_FIELDS + compare.LINEAGE
    )
    assert compare.read_runs(tmp_path / "new.csv")[0].lineage == run.lineage


def test_a_convnet_of_another_width_is_its_own_method() -> None:
    from nerfrl.models.records import EncoderInfo

    info = PolicyInfo(
        {"env": "door", "seed": 0, "normalize": True}, "NeRF-RL comp.+image", {}, 8, {}
    )

    def named(**config: object) -> str:
        return compare.label(
            info,
            EncoderInfo(
                encoder="image", spec={}, decoder="comp-nerf", config={"epochs": 6, **config}
            ),
        )

    assert (
        named(cnn="convnet")
        == named(cnn="convnet", cnn_width=32)
        == named(cnn="resnet18", cnn_width=16)
    )
    assert named(cnn="convnet", cnn_width=16) == "NeRF-RL comp.+image, width 16 (standardised)"
    field_info = PolicyInfo(
        {"env": "door", "seed": 0, "normalize": True}, "NeRF-RL comp.+field", {}, 8, {}
    )
    field_config = {"encoder": "field", "cnn": "convnet", "cnn_width": 8}
    field = compare.label(
        field_info, EncoderInfo(encoder="field", spec={}, decoder="comp-nerf", config=field_config)
    )
    assert field == "NeRF-RL comp.+field (standardised)"  # a field encoder has no convnet width


def test_a_ppo_setting_other_than_sb3s_defaults_is_its_own_method() -> None:
    """A screen's runs (n_steps 512 beside SB3's 2048) never pool under one name; the
    defaults, written out or left out, name nothing."""
    import inspect

    from stable_baselines3 import PPO

    from nerfrl.names import PPO_DEFAULTS
    from nerfrl.stages.ppo import Config

    sb3 = inspect.signature(PPO.__init__).parameters
    assert all(sb3[k].default == v for k, v in PPO_DEFAULTS.items() if k != "n_envs")
    assert all(getattr(Config(env="push"), k) == v for k, v in PPO_DEFAULTS.items())

    def named(state: str, **config: object) -> str:
        info = PolicyInfo({"env": "push", "state": state, **config}, state.title(), None, 8, {})
        return compare.label(info, None)

    assert named("keypoints") == named("keypoints", **PPO_DEFAULTS) == "Keypoints"
    assert named("keypoints", n_steps=512) == "Keypoints, n_steps 512"
    three = named("pose", n_envs=8, n_steps=256, learning_rate=1e-4)
    assert three == "Pose, 8 envs, n_steps 256, learning_rate 0.0001"
    assert named("random", n_envs=8) == "Random"
