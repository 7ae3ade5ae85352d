"""Bad input, table-driven: one line naming the problem and the valid choices, exit code 2, the
store untouched. A bug is not bad input: exit 1 and the --debug hint."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfrl import stages
from tests.conftest import PPO, run_cli

# (arguments, where {stage} is the chain's artifact id of that stage; text the line must hold)
CASES: list[tuple[tuple[str, ...], str]] = [
    (("collect", "cartpole"), "valid: mug, push, door"),
    (("collect", "push", "--n", "0"), "n = 0 is invalid; valid: > 0"),
    (("collect", "push", "--res", "-4"), "res = '-4' is invalid; valid: a side (64) or height"),
    (("collect", "push", "--res", "150x0"), "res = (150, 0) is invalid; valid: > 0"),
    (("collect", "push", "--workers", "0"), "workers = 0"),
    (("collect", "push", "--seed", "-1"), "seed = -1 is invalid; valid: >= 0"),
    (("collect", "push", "--preset", "huge"), "unknown preset 'huge' for collect; valid: tiny"),
    (("pretrain", "--data", "{collect}", "--lr", "0"), "lr = 0.0 is invalid; valid: > 0"),
    (("pretrain", "--data", "{collect}", "--latent", "0"), "latent = 0"),
    (("pretrain", "--data", "{collect}", "--epochs", "-1"), "epochs = -1"),
    (("pretrain", "--data", "{collect}", "--decoder", "gan"), "valid decoders: comp-nerf"),
    (
        ("pretrain", "--data", "{collect}", "--encoder", "field", "--decoder", "curl"),
        "cannot train encoder 'field'; valid: image",
    ),
    (("pretrain", "--data", "{collect}", "--norm", "layer"), "valid: batch, group, none"),
    (("pretrain", "--data", "{collect}", "--cnn", "vgg"), "valid: resnet18, convnet"),
    (("pretrain", "--data", "{collect}", "--cnn-width", "12"), "valid: 8, 16, 32, 64"),
    (("pretrain", "--data", "{collect}", "--field", "grid"), "valid: mlp, triplane"),
    (("pretrain", "--data", "{collect}", "--plane-res", "20"), "valid: 8, 16, 32, 64, 128"),
    (("pretrain", "--data", "{collect}", "--fg-fraction", "1.5"), "valid: 0 to 1"),
    (("pretrain", "--data", "{collect}", "--device", "tpu"), "valid: auto, cpu, cuda, cuda:N"),
    (("pretrain", "--data", "{collect}", "--device", "cuda:x"), "device = 'cuda:x'"),
    (("pretrain", "--data", "{freeze}"), "is a freeze artifact; expected a collect one"),
    (("pretrain", "--data", "abc"), "malformed artifact id 'abc'"),
    (("pretrain", "--data", "000000"), "no artifact '000000'"),
    (("freeze", "--from", "{pretrain}", "--checkpoint", "7"), "not found; valid: best, last"),
    (("freeze", "--from", "{pretrain}", "--checkpoint", "latest"), "checkpoint = 'latest'"),
    (("freeze", "--from", "{pretrain}", "--probe-fit", "0"), "probe_fit = 0"),
    (("render", "{pretrain}", "--sample", "999"), "sample = 999 is out of range; valid: 0..11"),
    (("render", "{pretrain}", "--views", "7"), "views = [7]; valid: 0..3"),
    (("render", "{pretrain}", "--mesh", "--mesh-res", "4"), "mesh_res = 4 is invalid; valid: >= 8"),
    (("render", "{collect}"), "is a collect artifact; expected a pretrain one"),
    (("render", "{pretrain}", "--checkpoint", "7"), "checkpoint '7' not found; valid: best, last"),
    (("eval", "--policy", "{ppo}", "--checkpoint", "final"), "valid: best, last or a number"),
    (("ppo", "--encoder", "{freeze}", "--steps", "0"), "steps = 0 is invalid; valid: > 0"),
    (("ppo", "--encoder", "{freeze}", "--batch-size", "1"), "batch_size >= 2"),
    (("ppo", "--state", "keypoints", "--env", "push", "--seed", "1000"), "seed < 1000"),
    (("ppo", "--state", "teleport", "--env", "push"), "valid: None, keypoints, pose, random"),
    (("ppo", "--state", "keypoints", "--env", "cartpole"), "valid: mug, push, door"),
    (("ppo", "--encoder", "{freeze}", "--state", "keypoints"), "not both"),
    (("ppo", "--encoder", "{freeze}", "--env", "door"), "was trained on push, not door"),
    (("ppo", "--encoder", "{collect}"), "expected a freeze or pretrain one"),
    (("eval", "--policy", "{state}", "--mask-perturb", "low"), "need an encoder policy"),
    (("eval", "--policy", "{ppo}", "--checkpoint", "75"), "no checkpoint at step 75; valid:"),
    (("eval", "--policy", "{ppo}", "--mask-perturb", "medium"), "valid: none, low, high"),
    (("eval", "--policy", "{ppo}", "--episodes", "0"), "episodes = 0"),
    (("compare", "{collect}"), "compare takes ppo runs"),
    (("compare", "{ppo}", "--confidence", "1.5"), "valid: both strictly between 0 and 1"),
    (("run", "no-such-experiment.toml"), "cannot read experiment file"),
    (("show", "zzzzzz"), "malformed artifact id"),
]


def snapshot(root: Path) -> dict[str, float]:
    """Every path under the store (dot folders too) with its modification time."""
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*")}


@pytest.mark.slow
@pytest.mark.parametrize(("args", "message"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_exit_2_and_leaves_the_store(
    chain: dict[str, str], args: tuple[str, ...], message: str
) -> None:
    store = Path(chain["store"])
    before = snapshot(store)
    code, out, err = run_cli(store, *(a.format(**chain) for a in args))
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
    assert snapshot(store) == before


# The cases that name no artifact of the chain: they need only a store, so the fast suite runs
# them too (the parametrized test above runs every case against the chain).
STANDALONE = [(a, m) for a, m in CASES if not any("{" in x for x in a)]


def test_bad_input_without_the_chain_is_one_line_exit_2_even_quiet(tmp_path: Path) -> None:
    """On a store holding an artifact, every standalone bad input exits 2 with one line naming
    the problem and no traceback, the same line under --quiet, and the store stays as it was:
    no artifact, work folder or lock appears."""
    from nerfrl.store import Store
    from tests import toy_stages
    from tests.toy_stages import SourceConfig

    store = tmp_path / "store"
    store.mkdir()
    toy_stages.load("toy_source").run(Store(store), SourceConfig(n=2), {})
    before = snapshot(store)
    assert {a[0] for a, _ in STANDALONE} >= {"collect", "pretrain", "ppo", "run", "show"}
    for args, message in STANDALONE:
        for quiet in ((), ("--quiet",)):
            code, out, err = run_cli(store, *quiet, *args)
            lines = err.strip().splitlines()
            assert code == 2, (args, err)
            assert len(lines) == 1 and lines[0].startswith("error: "), (args, err)
            assert message in lines[0] and "Traceback" not in err, (args, err)
            assert out == "", (args, out)
            assert snapshot(store) == before, args


def test_bad_input_exits_2_from_the_shell(tmp_path: Path) -> None:
    """The process's exit status is 2 (what a script sees), stdout is empty and stderr one line."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "nerfrl", "--store", str(tmp_path), "collect", "cartpole"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == "", done
    assert done.stderr.count("\n") == 1 and "valid: mug, push, door" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_bug_exits_1_with_the_debug_hint(chain: dict[str, str], monkeypatch) -> None:
    module = stages.load("ppo").module

    def broken(*args: object) -> None:
        raise ZeroDivisionError("injected")

    monkeypatch.setattr(module, "run", broken)
    code, _, err = run_cli(
        Path(chain["store"]), "ppo", "--state", "random", "--env", "push", "--seed", "7", *PPO
    )
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "ZeroDivisionError: injected" in lines[0]
    assert "--debug" in lines[0]
    # numpy's and torch's ValueErrors are bugs too, not bad input
    monkeypatch.setattr(module, "run", lambda *a: int("not a number"))
    code, _, err = run_cli(
        Path(chain["store"]), "ppo", "--state", "random", "--env", "push", "--seed", "7", *PPO
    )
    assert code == 1 and "ValueError" in err and "--debug" in err
