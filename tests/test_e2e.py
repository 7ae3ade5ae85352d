"""End to end through the CLI: every stage on a tiny config, then the demo even smaller."""

from __future__ import annotations

import io
import json
import tomllib
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

from PIL import Image

from nerfrl.cli import main
from nerfrl.experiment import Experiment, expand
from nerfrl.store import Store

ROOT = Path(__file__).resolve().parents[1]


def cli(store: Path, *args: str) -> str:
    """Run one command; assert it succeeded; return its last stdout line (the artifact id)."""
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        code = main(["--store", str(store), *args])
    assert code == 0, e.getvalue()
    return o.getvalue().strip().splitlines()[-1]


def test_every_stage_through_the_cli(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    data = cli(store, "collect", "push", "--n", "12", "--res", "24", "--workers", "1")
    assert cli(store, "collect", "push", "--n", "12", "--res", "24", "--workers", "2") == data
    pre = cli(
        store, "pretrain", "--encoder", "image", "--decoder", "comp-nerf", "--data", data[:8],
        "--epochs", "1", "--rays", "16", "--samples", "8", "--device", "cpu",
    )
    frozen = cli(store, "freeze", "--from", pre[:8], "--checkpoint", "last")
    rendered = cli(store, "render", pre[:8], "--sample", "0", "--no-orbit")
    policy = cli(
        store, "ppo", "--encoder", frozen[:8], "--steps", "128", "--eval-every", "64",
        "--eval-episodes", "1", "--n-envs", "1",
    )
    evaluated = cli(store, "eval", "--policy", policy[:8], "--episodes", "2", "--video", "1")
    state = cli(store, "ppo", "--state", "keypoints", "--env", "push", "--steps", "128",
                "--eval-every", "64", "--eval-episodes", "1", "--n-envs", "1")
    compared = cli(store, "compare", policy[:8], state[:8])
    s = Store(store)
    for stage, id in [("collect", data), ("pretrain", pre), ("freeze", frozen),
                      ("render", rendered), ("ppo", policy), ("eval", evaluated),
                      ("compare", compared)]:
        a = s.find(stage, id)
        assert a is not None, stage
        assert s.verify(a) == []
    assert s.find("ppo", policy).manifest["inputs"] == {"encoder": frozen}
    assert s.find("freeze", frozen).manifest["env"] == "push"
    assert list(s.find("compare", compared).path.glob("*.png"))
    gifs = list(s.find("eval", evaluated).path.glob("videos/*.gif"))
    assert gifs
    with Image.open(gifs[0]) as gif:  # 4 views side by side, above the NeRF reconstruction
        assert gif.size == (4 * 24, 2 * 24)


def test_demo_at_an_even_smaller_size_runs_end_to_end_and_then_reuses(tmp_path: Path) -> None:
    raw = tomllib.loads((ROOT / "experiments" / "demo.toml").read_text())
    raw["seeds"] = [0]
    raw["collect"] = {"n": 12, "res": 24}
    raw["pretrain"] = {"epochs": 1, "rays": 16, "samples": 8}
    raw["ppo"] = {"steps": 128, "eval_every": 64, "eval_episodes": 1, "n_envs": 1,
                  "n_steps": 64, "batch_size": 32}
    raw["eval"] = {"episodes": 2}
    lines = []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {json.dumps(vv)}" for kk, vv in v.items()]
    path = tmp_path / "demo-mini.toml"
    path.write_text("\n".join(lines) + "\n")
    store = tmp_path / "store"
    store.mkdir()
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "run", str(path)]) == 0, e.getvalue()
    plan = expand(Experiment.load(path))
    s = Store(store)
    assert {n.id for n in plan.nodes} <= {a.id for a in s.artifacts()}
    assert "final success" in o.getvalue() and ".png" in o.getvalue()
    before = {a.id: a.manifest["created"] for a in s.artifacts()}
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        assert main(["--store", str(store), "run", str(path)]) == 0
    assert {a.id: a.manifest["created"] for a in s.artifacts()} == before
