"""The experiment page: a folder that opens anywhere, every image it shows loading in a browser.

The store holds the plan of a small experiment (two methods on push, an eval of each, a render
with geometry), every artifact at the id the plan computes. The compare is the real stage over
the runs; the other artifacts are stand-ins holding the files and metrics their stages write.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

from nerfrl import experiment, page, stages
from nerfrl.rl.policy import PolicyInfo
from nerfrl.stages import split_params
from nerfrl.store import Artifact, Store
from tests.conftest import run_cli

CHROMIUM = Path("/usr/bin/chromium")
EXPERIMENT = """
name = "page check"
envs = ["push"]
methods = ["comp+image", "keypoints"]
mask_perturb = ["none"]
note = "A small plan for the page test."

[render]
mesh = true
geometry = 1
"""


def picture(path: Path, colour: tuple[int, int, int], frames: int = 1) -> None:
    """A small image (a GIF of `frames` frames)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [
        Image.new("RGB", (96, 48), tuple(c // (k + 1) for c in colour)) for k in range(frames)
    ]
    images[0].save(path, save_all=frames > 1, append_images=images[1:], duration=100)


def stand_in(node: experiment.Node, out: Path) -> dict[str, Any]:
    """The files and metrics of the node's stage (the page reads nothing else)."""
    cfg = node.cfg
    if node.stage == "pretrain":
        picture(out / "quality.png", (200, 60, 60))
        picture(out / "grids" / "epoch_0000.png", (60, 200, 60))
        picture(out / "grids" / "epoch_0001.png", (60, 60, 200))
        return {
            "steps": 32,
            "best_epoch": 1,
            "psnr_region": 14.25,
            "psnr_region_gain": 3.5,
            "mlp_r2_mean": 0.61,
            "untrained_psnr_region": 9.0,
            "untrained_psnr_region_gain": 0.25,
            "untrained_mlp_r2_mean": 0.12,
        }
    if node.stage == "freeze":
        spec = {"env": "push", "objects": ["box", "pusher"], "views": 4, "res": [64, 64]}
        info = {"encoder": "image", "decoder": "comp-nerf", "spec": spec, "config": {}}
        (out / "encoder.json").write_text(json.dumps(info))
    if node.stage == "render":
        picture(out / "mesh.png", (120, 120, 30))
        return {
            "epoch": 1,
            "iou_box": 0.5,
            "iou_pusher": 0.25,
            "iou_mean": 0.375,
            "chamfer_mm_mean": 9.5,
        }
    if node.stage == "ppo":
        method = "Keypoints" if cfg.state else "NeRF-RL comp.+image"
        PolicyInfo(asdict(cfg), method, None, 8, {}).write(out)
        curve = [{"step": s, "success_rate": s / 4096, "mean_return": 0.0} for s in (0, 1024, 2048)]
        (out / "curve.json").write_text(json.dumps(curve))
        return {"method": method}
    if node.stage == "eval":
        policy = node.inputs["policy"]
        picture(out / "videos" / "episode_000.gif", (30, 150, 150), frames=3)
        method = "Keypoints" if policy.cfg.state else "NeRF-RL comp.+image"
        return {
            "episodes": 4,
            "success_rate": 0.5,
            "ci_low": 0.15,
            "ci_high": 0.85,
            "checkpoint_step": 2048,
            "method": method,
            "env": "push",
        }
    return {}


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[experiment.Plan, Store]:
    root = tmp_path_factory.mktemp("page")
    (root / "page-check.toml").write_text(EXPERIMENT)
    plan = experiment.load_plan(root / "page-check.toml")
    (root / "store").mkdir()
    store = Store(root / "store")
    done: dict[str, Artifact] = {}
    for n in plan.nodes:
        inputs = {slot: done[up.id] for slot, up in n.inputs.items()}
        if n.stage == "compare":
            result = stages.load("compare").run(store, n.cfg, inputs)
        else:
            params = split_params(n.cfg)[0]
            version = stages.load(n.stage).version
            result = store.build(
                n.stage, version, params, inputs, lambda out, n=n: stand_in(n, Path(out))
            )
        assert result.artifact.id == n.id
        done[n.id] = result.artifact
    return plan, store


@pytest.fixture(scope="module")
def written(built: tuple[experiment.Plan, Store], tmp_path_factory: pytest.TempPathFactory) -> Path:
    plan, store = built
    reused = {n.id: n.stage == "collect" for n in plan.nodes}
    return page.write_page(plan, store, tmp_path_factory.mktemp("site") / "page", reused)


def sources(index: Path) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', index.read_text())


def test_the_page_shows_plan_lineage_curves_reports_rollouts_and_geometry(
    built: tuple[experiment.Plan, Store], written: Path
) -> None:
    plan, store = built
    text = written.read_text()
    for n in plan.nodes:  # every node with its short id and status; inputs link to their rows
        assert f'id="n-{n.id[:12]}"' in text and n.label in text
        for slot, id in store.find(n.stage, n.id).manifest["inputs"].items():
            assert f'{slot}: <a href="#n-{id[:12]}">' in text
    assert text.count(">reused<") == 1 and text.count("<td>ran</td>") == len(plan.nodes) - 1
    assert "IQM final" in text and "Keypoints" in text  # compare's summary.md as a table
    assert "<td>MLP probe R²</td><td>0.61</td><td>0.12</td>" in text  # beside the untrained
    assert "<td>push comp+image @best</td><td>1</td><td>0.5</td><td>0.25</td><td>9.5</td>" in text
    shown = sources(written)
    assert sum(s.endswith(".gif") for s in shown) == 2  # one rollout per method
    assert any("curves_push" in s for s in shown) and any("epoch_0001" in s for s in shown)
    assert "success 0.5 [0.15, 0.85] over 4 test episodes" in text


def test_the_folder_is_self_contained(written: Path) -> None:
    text = written.read_text()
    links = re.findall(r'(?:src|href)="([^"]+)"', text)
    assert links and all(not re.match(r"[a-z]+:|/|\.\.", link) for link in links)
    files = [link for link in links if not link.startswith("#")]
    assert all((written.parent / link).is_file() for link in files)
    assert str(written.parent.parent) not in text and "/store/" not in text


def test_report_writes_the_page_into_the_store_or_out(
    built: tuple[experiment.Plan, Store], tmp_path: Path
) -> None:
    plan, store = built
    file = store.root.parent / "page-check.toml"
    code, out, err = run_cli(store.root, "report", str(file))
    assert code == 0, err
    assert Path(out.strip()) == store.root / "pages" / "page-check" / "index.html"
    assert f"{len(plan.nodes)} of {len(plan.nodes)} artifacts" in err
    assert "<td>built</td>" in Path(out.strip()).read_text()  # no run: built, not reused/ran
    assert Store(store.root).artifacts() == store.artifacts()  # the pages are no artifacts
    code, out, err = run_cli(store.root, "report", str(file), "--out", str(tmp_path / "x"))
    assert code == 0 and out.strip() == str(tmp_path / "x" / "index.html")
    code, _, err = run_cli(store.root, "report", str(tmp_path / "absent.toml"))
    assert code == 2 and "cannot read experiment file" in err


def chromium(*args: str, profile: Path) -> str:
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
    ]
    done = subprocess.run(
        [str(CHROMIUM), *flags, *args], capture_output=True, text=True, timeout=120, check=True
    )
    return done.stdout


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium")
def test_every_image_loads_in_a_headless_browser(written: Path, tmp_path: Path) -> None:
    n = len(sources(written))
    assert n == 7  # 1 curve figure, quality + 2 grids, 2 rollouts, 1 mesh
    dom = chromium("--dump-dom", written.as_uri(), profile=tmp_path / "profile")
    assert f'data-images-loaded="{n}/{n}"' in dom
    broken = tmp_path / "broken"
    shutil.copytree(written.parent, broken)
    (broken / sources(written)[0]).unlink()  # the marker counts an image that did not load
    dom = chromium("--dump-dom", (broken / "index.html").as_uri(), profile=tmp_path / "profile")
    assert f'data-images-loaded="{n - 1}/{n}"' in dom
    shot = tmp_path / "page.png"
    chromium(
        f"--screenshot={shot}", "--window-size=1200,2000", written.as_uri(), profile=tmp_path / "p"
    )
    with Image.open(shot) as image:
        assert image.size == (1200, 2000)
        assert len(image.convert("RGB").getcolors(maxcolors=1 << 16) or range(1 << 16)) > 50
