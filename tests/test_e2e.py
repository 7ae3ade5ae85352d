"""End to end through the CLI: every stage on a tiny config, then the demo even smaller."""

from __future__ import annotations

import io
import json
import os
import shutil
import tomllib
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
import trimesh
from PIL import Image

from nerfrl.cli import main
from nerfrl.experiment import Experiment, expand
from nerfrl.store import Store
from tests.conftest import CONVNET, CONVNET_FLAGS, PPO, cli, cli_out, run_cli

STAGES = ("collect", "pretrain", "freeze", "render", "ppo", "eval", "compare")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_every_stage_through_the_cli(chain: dict[str, str]) -> None:
    s = Store(Path(chain["store"]))
    for stage in STAGES:
        a = s.find(stage, chain[stage])
        assert a is not None, stage
        assert s.verify(a) == []
    assert s.find("ppo", chain["ppo"]).manifest["inputs"] == {"encoder": chain["freeze"]}
    assert s.find("freeze", chain["freeze"]).manifest["env"] == "push"
    assert list(s.find("compare", chain["compare"]).path.glob("*.png"))
    meshed = s.find("render", chain["mesh"])
    listing = json.loads((meshed.path / "meshes" / "meshes.json").read_text())
    assert set(listing["meshes"]) == {"box", "pusher", "composed"}
    for name, m in listing["meshes"].items():  # what was extracted loads back; empty says why
        assert m["files"] or "no surface" in m["note"], name
        for f in m["files"]:
            assert len(trimesh.load(meshed.path / "meshes" / f, force="mesh").faces) == m["faces"]
    report = json.loads((s.find("pretrain", chain["pretrain"]).path / "report.json").read_text())
    for row in report:  # every report meshes its geometry sample against the truth
        assert 0 <= row["iou_box"] <= 1 and 0 <= row["iou_pusher"] <= 1 and "empty_box" in row
    geometry = json.loads((meshed.path / "geometry.json").read_text())
    assert len(geometry["samples"]) == 2 and 0 <= geometry["iou_mean"] <= 1
    assert (meshed.path / "mesh.png").is_file()
    reported = s.find("render", chain["report"])
    assert reported.manifest["inputs"] == {"pretrain": chain["pretrain"], "data": chain["collect"]}
    gain = json.loads((reported.path / "report.json").read_text())["psnr_region_gain"]
    assert reported.manifest["metrics"]["report_psnr_region_gain"] == gain
    assert "iou_mean" not in reported.manifest["metrics"]  # a mesh's geometry, not the report's
    gifs = list(s.find("eval", chain["eval"]).path.glob("videos/*.gif"))
    assert gifs
    with Image.open(gifs[0]) as gif:  # 4 views side by side, above the NeRF reconstruction
        assert gif.size == (4 * 24, 2 * 24)


@pytest.mark.slow
def test_a_moved_or_copied_store_keeps_working_with_the_same_ids(
    chain: dict[str, str], tmp_path: Path
) -> None:
    """Artifacts name their inputs by id only: no path of the machine inside any file."""
    root = Path(chain["store"])
    for f in root.rglob("*"):
        if f.is_file() and f.suffix in (".json", ".csv", ".md", ".txt"):
            assert str(root.parent) not in f.read_text(), f
    moved, copied = tmp_path / "moved", tmp_path / "elsewhere" / "copy"
    shutil.copytree(root, tmp_path / "built-here")
    shutil.move(tmp_path / "built-here", moved)  # the path it was built at is gone
    shutil.copytree(root, copied)
    for store in (copied, moved):  # the copy: lineage and reuse; the moved one: everything
        assert cli(store, "verify").endswith(f"{len(Store(store).artifacts())} artifacts verified")
        assert "collect " + chain["collect"][:12] in cli_out(store, "show", chain["eval"][:8])
        assert cli(store, "ppo", "--encoder", chain["freeze"][:8], *PPO) == chain["ppo"]
        if store == copied:
            continue
        assert (
            cli(store, "freeze", "--from", chain["pretrain"][:8], "--checkpoint", "last")
            == chain["freeze"]
        )
        assert (
            cli(store, "render", chain["pretrain"][:8], "--sample", "0", "--no-orbit")
            == chain["render"]
        )
        assert (
            cli(store, "eval", "--policy", chain["ppo"][:8], "--episodes", "2", "--video", "1")
            == chain["eval"]
        )
        assert cli(store, "compare", chain["ppo"][:8], chain["state"][:8]) == chain["compare"]
        # new work in the moved store follows its lineage there: other options, new artifacts
        assert (
            cli(store, "render", chain["pretrain"][:8], "--sample", "1", "--no-orbit")
            != chain["render"]
        )
        assert cli(store, "eval", "--policy", chain["ppo"][:8], "--episodes", "1") != chain["eval"]


@pytest.mark.slow
def test_demo_at_an_even_smaller_size_runs_end_to_end_and_then_reuses(tmp_path: Path) -> None:
    raw = tomllib.loads((ROOT / "experiments" / "demo.toml").read_text())
    raw["seeds"], raw["preset"] = [0], "tiny"
    raw["methods"] = ["comp+image", "keypoints"]  # one learned and one state method
    raw["collect"] = {"n": 12, "res": 24}
    raw["pretrain"] = {"epochs": 1, "rays": 16, "samples": 8, **CONVNET}  # the demo's CNN
    raw["ppo"] = {
        "steps": 64,
        "eval_every": 64,
        "eval_episodes": 1,
        "n_envs": 1,
        "n_steps": 64,
        "batch_size": 32,
        "normalize": True,
        "keypoints": {"steps": 128},
    }
    raw["eval"] = {"episodes": 2}
    raw["render"] = {"mesh": True, "mesh_res": 16, "geometry": 1, "orbit": False}
    lines = []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    tables = [(k, v) for k, v in raw.items() if isinstance(v, dict)]
    while tables:
        k, v = tables.pop(0)
        lines.append(f"[{k}]")
        lines += [f"{kk} = {json.dumps(vv)}" for kk, vv in v.items() if not isinstance(vv, dict)]
        tables += [(f"{k}.{kk}", vv) for kk, vv in v.items() if isinstance(vv, dict)]
    path = tmp_path / "demo-mini.toml"
    path.write_text("\n".join(lines) + "\n")
    store = tmp_path / "store"
    store.mkdir()
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "run", str(path)]) == 0, e.getvalue()
    assert "expected: about" in e.getvalue() and "ran in" in e.getvalue()  # timed first
    plan = expand(Experiment.load(path))
    s = Store(store)
    assert {n.id for n in plan.nodes} <= {a.id for a in s.artifacts()}
    assert "final success" in o.getvalue() and ".png" in o.getvalue()
    assert "door comp+image: " in o.getvalue() and "quality.png" in o.getvalue()
    assert "IoU pusher" in o.getvalue()  # the table of the surfaces' geometry
    steps = {
        n.label: s.find("ppo", n.id).manifest["metrics"]["steps"]
        for n in plan.nodes
        if n.stage == "ppo"
    }
    assert steps["door keypoints seed 0"] > steps["door comp+image @best seed 0"]
    before = {a.id: a.manifest["created"] for a in s.artifacts()}
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "run", str(path)]) == 0
    assert {a.id: a.manifest["created"] for a in s.artifacts()} == before


@pytest.mark.slow
def test_ppo_takes_a_pretrain_artifact_and_freezes_it_through_the_store(
    chain: dict[str, str], tmp_path: Path
) -> None:
    """The sequence collect, pretrain, ppo, compare works as typed: no `nerfrl freeze` needed."""
    store = tmp_path / "store"
    shutil.copytree(chain["store"], store)
    pre = Store(store).find("pretrain", chain["pretrain"])
    os.utime(pre.path / "manifest.json")  # the newest encoder-ish artifact is now the pretrain
    code, out, err = run_cli(store, "ppo", *PPO, "--seed", "3")
    assert code == 0, err
    assert f"using pretrain {pre.short}" in err and "froze pretrain" in err
    policy = Store(store).find("ppo", out.strip().splitlines()[-1])
    frozen = Store(store).find_id(policy.manifest["inputs"]["encoder"])
    assert frozen.stage == "freeze" and frozen.manifest["inputs"]["pretrain"] == pre.id
    assert frozen.manifest["params"]["checkpoint"] == "best"
    again = cli(store, "ppo", "--encoder", pre.id[:8], *PPO, "--seed", "3")  # reused, frozen once
    assert again == policy.id and len(Store(store).artifacts("freeze")) == 2
    assert cli(store, "compare")


@pytest.mark.slow
def test_non_square_images_end_to_end(tmp_path: Path) -> None:
    """`--res HxW` through collect, pretrain (native resolution), freeze, render and ppo."""
    store = tmp_path / "store"
    store.mkdir()
    data = cli(store, "collect", "door", "--n", "12", "--res", "24x32", "--workers", "1")
    s = Store(store)
    assert s.find("collect", data).manifest["params"]["res"] == [24, 32]
    pre = cli(
        store,
        "pretrain",
        "--data",
        data[:8],
        "--epochs",
        "1",
        "--rays",
        "16",
        "--samples",
        "8",
        *CONVNET_FLAGS,
    )
    frozen = cli(store, "freeze", "--from", pre[:8], "--checkpoint", "last")
    assert json.loads((s.find("freeze", frozen).path / "encoder.json").read_text())["spec"][
        "res"
    ] == [24, 32]
    rendered = cli(store, "render", pre[:8], "--no-orbit")
    with Image.open(s.find("render", rendered).path / "views.png") as views:
        assert views.size == (4 * 32, 4 * 24)  # 4 views wide; input, composed, 2 objects high
    policy = cli(store, "ppo", "--encoder", frozen[:8], *PPO)
    assert s.find("ppo", policy).manifest["params"]["res"] == [24, 32]
