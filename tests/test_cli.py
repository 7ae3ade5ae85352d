"""The CLI's store commands and its error contract: one line, exit 2, no traceback, store intact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from nerfrl import stages
from nerfrl.cli import main
from nerfrl.store import Store
from tests import toy_stages
from tests.toy_stages import DoubleConfig, SourceConfig


@pytest.fixture
def store(tmp_path: Path) -> Store:
    root = tmp_path / "store"
    root.mkdir()
    return Store(root)


@pytest.fixture
def built(store: Store) -> tuple:
    s = toy_stages.load("toy_source").run(store, SourceConfig(n=2), {}).artifact
    d = toy_stages.load("toy_double").run(store, DoubleConfig(), {"src": s}).artifact
    return s, d


def run(store: Store | Path, *args: str) -> tuple[int, str, str]:
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    o, e = io.StringIO(), io.StringIO()
    root = store.root if isinstance(store, Store) else store
    with redirect_stdout(o), redirect_stderr(e):
        code = main(["--store", str(root), *args])
    return code, o.getvalue(), e.getvalue()


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_cli_start_up_imports_no_torch_or_mujoco() -> None:
    """The CLI and every stage module import (a failing import fails the test) without the
    heavy libraries, so `nerfrl --help` and `nerfrl ls` answer at once."""
    code = (
        "import sys, nerfrl.cli, nerfrl.stages as s\n"
        "for name in s.STAGES:\n"
        "    s.load(name)\n"
        "heavy = ('torch', 'mujoco', 'stable_baselines3', 'zarr')\n"
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_python_dash_m_works() -> None:
    out = subprocess.run([sys.executable, "-m", "nerfrl", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "collect" in out.stdout and "pretrain" in out.stdout and "ppo" in out.stdout


def test_ls_and_json(store: Store, built: tuple) -> None:
    s, d = built
    code, out, _ = run(store, "ls")
    assert code == 0 and s.short in out and d.short in out and "toy_double" in out
    code, out, _ = run(store, "ls", "--json")
    assert code == 0 and {m["id"] for m in json.loads(out)} == {s.id, d.id}


def test_show_prints_lineage(store: Store, built: tuple) -> None:
    s, d = built
    code, out, _ = run(store, "show", d.id[:8])
    assert code == 0 and d.id in out and f"src: toy_source {s.short}" in out
    code, out, _ = run(store, "show", d.id[:8], "--json")
    assert json.loads(out)["inputs"] == {"src": s.id}


def test_verify_names_the_bad_file_and_exits_1(store: Store, built: tuple) -> None:
    s, _ = built
    assert run(store, "verify")[0] == 0
    f = s.path / "chunk1.txt"
    f.write_bytes(bytes([f.read_bytes()[0] ^ 1]) + f.read_bytes()[1:])
    code, out, _ = run(store, "verify")
    assert code == 1 and f"toy_source/{s.short}: chunk1.txt: sha256 mismatch" in out
    assert run(store, "verify", s.id[:7])[0] == 1


def test_rm_refuses_dependents_then_force(store: Store, built: tuple) -> None:
    s, d = built
    before = snapshot(store.root)
    code, _, err = run(store, "rm", s.id[:8])
    assert code == 2 and "input of toy_double" in err and "--force" in err
    assert snapshot(store.root) == before
    assert run(store, "rm", s.id[:8], "--force")[0] == 0
    assert store.find("toy_source", s.id) is None and store.find("toy_double", d.id) is not None


def test_gc_removes_leftovers_of_dead_builders(store: Store) -> None:
    leftover = store.tmp / ("ab" * 32 + "-deadbeef")
    leftover.mkdir(parents=True)
    (leftover / "half.bin").write_bytes(b"x")
    code, out, _ = run(store, "gc", "--dry-run")
    assert code == 0 and "would remove" in out and leftover.exists()
    resumable = store.tmp / ("cd" * 32 + "-resume")  # a killed ppo run's last resume point
    resumable.mkdir()
    code, out, _ = run(store, "gc")
    assert code == 0 and "1 leftovers" in out and not leftover.exists()
    assert resumable.exists() and "resumes it" in out
    code, out, _ = run(store, "gc", "--all")
    assert code == 0 and "1 leftovers" in out and not resumable.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["show", "xyz"], "malformed artifact id 'xyz'"),
        (["show", "abcdef12"], "no artifact 'abcdef12'"),
        (["ls", "--stage", "nope"], "unknown stage 'nope'; valid: collect, pretrain"),
        (["rm", "12345"], "malformed artifact id"),
        (["freeze", "--from", "abcdef12"], "no artifact 'abcdef12'"),
        (["ppo", "--single-shape"], "--single-shape is for --state runs"),
    ],
)
def test_user_errors_are_one_line_exit_2_and_change_nothing(
    store: Store, built: tuple, args: list[str], message: str
) -> None:
    before = snapshot(store.root)
    code, out, err = run(store, *args)
    assert code == 2, (out, err)
    assert message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert snapshot(store.root) == before


def test_ambiguous_prefix_lists_matches(store: Store) -> None:
    for id in ("abcdef01" + "0" * 56, "abcdef02" + "0" * 56):
        p = store.root / "toy_source" / id
        p.mkdir(parents=True)
        (p / "manifest.json").write_text(json.dumps({"stage": "toy_source", "id": id}))
    code, _, err = run(store, "show", "abcdef")
    assert code == 2 and "ambiguous" in err and "abcdef01" in err and "abcdef02" in err


def test_missing_store(tmp_path: Path) -> None:
    code, _, err = run(tmp_path / "absent", "ls")
    assert code == 2 and "does not exist" in err and "--store" in err
    file_store = tmp_path / "a-file"
    file_store.write_text("")
    assert run(file_store, "ls")[0] == 2


def _main_in(cwd: Path, monkeypatch: pytest.MonkeyPatch, *args: str) -> tuple[int, str]:
    """(exit code, stderr) of the CLI run from `cwd`, without --store."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    monkeypatch.chdir(cwd)
    e = io.StringIO()
    with redirect_stdout(io.StringIO()), redirect_stderr(e):
        code = main(list(args))
    return code, e.getvalue()


def test_the_default_store_is_created_on_first_use(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("NERFRL_STORE", raising=False)
    assert _main_in(tmp_path, monkeypatch, "ls") == (0, "")
    assert (tmp_path / "artifacts").is_dir()
    toy_stages.load("toy_source").run(Store(tmp_path / "artifacts"), SourceConfig(n=2), {})
    assert _main_in(tmp_path, monkeypatch, "verify")[0] == 0  # and used as it is from then on


def test_a_named_store_that_does_not_exist_stays_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NERFRL_STORE", str(tmp_path / "typo"))
    code, err = _main_in(tmp_path, monkeypatch, "ls")
    assert code == 2 and "typo does not exist" in err
    monkeypatch.delenv("NERFRL_STORE")
    code, err = _main_in(tmp_path, monkeypatch, "--store", "elsewhere", "ls")
    assert code == 2 and "elsewhere does not exist" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing created


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_store(store: Store) -> None:
    store.root.chmod(0o500)
    try:
        code, _, err = run(store, "gc")
        assert code == 2 and "not writable" in err
    finally:
        store.root.chmod(0o700)


def test_corrupt_manifest_is_a_clear_error(store: Store, built: tuple) -> None:
    s, _ = built
    (s.path / "manifest.json").write_text("{not json")
    code, _, err = run(store, "ls")
    assert code == 2 and "is not valid JSON" in err and str(s.path) in err


def test_store_from_environment(
    store: Store, built: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NERFRL_STORE", str(store.root))
    import io
    from contextlib import redirect_stdout

    o = io.StringIO()
    with redirect_stdout(o):
        assert main(["ls", "--json"]) == 0
    assert len(json.loads(o.getvalue())) == 2


def test_debug_shows_the_traceback(store: Store) -> None:
    with pytest.raises(Exception, match="malformed"):
        run(store, "--debug", "show", "xyz")


def test_unknown_stage_name() -> None:
    with pytest.raises(stages.ConfigError, match="unknown stage 'nope'; valid: collect"):
        stages.load("nope")


def test_a_real_stage_prints_only_its_id_on_stdout(tmp_path: Path) -> None:
    """Progress and chatter go to stderr, so `id=$(nerfrl collect ...)` captures just the id
    (a progress bar on stdout once killed a long run when its reader went away)."""
    cmd = [
        sys.executable,
        "-m",
        "nerfrl",
        "--store",
        str(tmp_path),
        "collect",
        "push",
        "--n",
        "4",
        "--res",
        "16",
        "--workers",
        "1",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    (artifact,) = Store(tmp_path).artifacts("collect")
    assert out.stdout == artifact.id + "\n"


def test_show_config_prints_each_value_with_its_source_and_builds_nothing(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    code = main(
        ["--store", str(store), "collect", "door", "--preset", "cpu", "--n", "10", "--show-config"]
    )
    assert code == 0 and Store(store).artifacts() == []


def fake_ppo_runs(store: Store) -> list[str]:
    """Two finished keypoint runs on push (seeds 0 and 1), built through the Store API as the
    ppo stage would lay them out (ppo.json and curve.json), without training anything."""
    from nerfrl.rl.policy import PolicyInfo

    ppo = stages.load("ppo")
    ids = []
    for seed, success in enumerate(([0.0, 0.4, 0.8], [0.1, 0.3, 0.9])):
        params = {"env": "push", "state": "keypoints", "seed": seed, "steps": 200}

        def write(out: Path, seed: int = seed, success: list[float] = success) -> dict:
            PolicyInfo({"env": "push", "seed": seed}, "Keypoints", None, 8, {}).write(out)
            curve = [
                {"step": s, "success_rate": v, "mean_return": v, "episodes": 0, "eval_episodes": 30}
                for s, v in zip((0, 100, 200), success, strict=True)
            ]
            (out / "curve.json").write_text(json.dumps(curve))
            return {"final_success": success[-1]}

        result = store.build("ppo", ppo.version, params, {}, write, extra={"env": "push"})
        ids.append(result.artifact.id)
    return ids


def test_compare_out_copies_the_figures_and_tables(store: Store, tmp_path: Path) -> None:
    runs = fake_ppo_runs(store)
    figs = tmp_path / "figs" / "nested"
    code, out, err = run(store, "compare", *(i[:8] for i in runs), "--out", str(figs))
    assert code == 0, err
    (artifact,) = store.artifacts("compare")
    assert out.strip().splitlines()[-1] == artifact.id
    assert f"plots copied to {figs}" in err
    made = {f.name for f in artifact.path.iterdir() if f.name != "manifest.json"}
    assert {"curves_push.png", "curves_push.svg", "curves_push.pdf", "summary.md"} <= made
    assert {f.name for f in figs.iterdir()} == made
    for name in made:
        assert (figs / name).read_bytes() == (artifact.path / name).read_bytes(), name
    assert "| push | Keypoints | 2 |" in (figs / "summary.md").read_text()
    # a second call reuses the artifact and copies it again, over what is there
    (figs / "summary.md").write_text("stale")
    code, _, err = run(store, "compare", *runs, "--out", str(figs))
    assert code == 0 and f"reused {artifact.id}" in err and len(store.artifacts("compare")) == 1
    assert (figs / "summary.md").read_bytes() == (artifact.path / "summary.md").read_bytes()


def test_quiet_silences_the_chatter_not_the_result_or_errors(store: Store, tmp_path: Path) -> None:
    """--quiet drops the "built", metrics, "reused" and "plots copied" lines on stderr; the id on
    stdout and a bad input's error line stay."""
    runs = fake_ppo_runs(store)
    figs = tmp_path / "figs"
    code, out, err = run(store, "--quiet", "compare", *runs, "--out", str(figs))
    (artifact,) = store.artifacts("compare")
    assert (code, out, err) == (0, artifact.id + "\n", "")
    assert (figs / "summary.md").exists()
    assert run(store, "--quiet", "compare", *runs) == (0, artifact.id + "\n", "")
    code, out, err = run(store, "compare", *runs, "--out", str(figs))
    assert code == 0 and out == artifact.id + "\n"
    assert f"reused {artifact.id}" in err and f"plots copied to {figs}" in err
    code, out, err = run(store, "--quiet", "show", "xyz")
    assert code == 2 and out == "" and err.startswith("error: malformed artifact id 'xyz'")
