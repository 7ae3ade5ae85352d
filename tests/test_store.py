"""The artifact store: ids, atomic publication, locking, reuse, verification, removal."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nerfrl.store import Store, StoreError, artifact_id, canonical_json
from tests import toy_stages
from tests.toy_stages import CALLS_ENV, DoubleConfig, SourceConfig

ROOT = Path(__file__).resolve().parents[1]

BUILD_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
from tests import toy_stages
from nerfrl.store import Store
cfg = toy_stages.SourceConfig(n={n}, delay={delay})
r = toy_stages.load("toy_source").run(Store({store!r}), cfg, {{}})
print(r.artifact.id, r.reused)
"""


def _spawn(
    store: Path, n: int = 4, delay: float = 0.0, calls: Path | None = None
) -> subprocess.Popen:
    env = {**os.environ, CALLS_ENV: str(calls)} if calls else dict(os.environ)
    code = BUILD_SCRIPT.format(root=str(ROOT), store=str(store), n=n, delay=delay)
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _calls(path: Path) -> list[str]:
    return path.read_text().split("\n")[:-1] if path.exists() else []


@pytest.fixture
def store(tmp_path: Path) -> Store:
    (tmp_path / "store").mkdir()
    return Store(tmp_path / "store")


@pytest.fixture
def calls(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "calls.txt"
    monkeypatch.setenv(CALLS_ENV, str(path))
    return path


def test_canonical_json_ignores_key_order_and_whitespace() -> None:
    assert canonical_json({"b": 1, "a": (1, 2)}) == canonical_json({"a": [1, 2], "b": 1})
    assert canonical_json({"a": 1}) == '{"a":1}'


def test_id_is_stable_across_processes() -> None:
    here = artifact_id("collect", 1, {"env": "push", "n": 3}, {"data": "ab" * 32})
    code = (
        "from nerfrl.store import artifact_id;"
        "print(artifact_id('collect', 1, {'n': 3, 'env': 'push'}, {'data': 'ab' * 32}))"
    )
    there = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "PYTHONHASHSEED": "123"},
    ).stdout.strip()
    assert here == there
    assert len(here) == 64 and set(here) <= set("0123456789abcdef")


@pytest.mark.parametrize(
    "change",
    [
        {"stage": "pretrain"},
        {"version": 2},
        {"params": {"env": "push", "n": 4}},
        {"params": {"env": "door", "n": 3}},
        {"params": {"env": "push", "n": 3, "extra": None}},
        {"inputs": {"data": "cd" * 32}},
        {"inputs": {"other": "ab" * 32}},
    ],
)
def test_id_changes_with_any_part(change: dict) -> None:
    base = {
        "stage": "collect",
        "version": 1,
        "params": {"env": "push", "n": 3},
        "inputs": {"data": "ab" * 32},
    }
    assert artifact_id(**base) != artifact_id(**{**base, **change})


def test_default_fields_enter_the_id_and_runtime_fields_do_not(store: Store, calls: Path) -> None:
    stage = toy_stages.load("toy_source")
    a = stage.run(store, SourceConfig(n=2, device="cpu"), {}).artifact
    b = stage.run(store, SourceConfig(n=2, device="cuda"), {})
    assert b.reused and b.artifact.id == a.id
    assert a.manifest["params"] == {"n": 2, "seed": 0, "delay": 0.0}
    assert a.manifest["runtime"] == {"device": "cpu"}


def test_manifest_records_files_versions_and_metrics(store: Store) -> None:
    a = toy_stages.load("toy_source").run(store, SourceConfig(n=3), {}).artifact
    m = a.manifest
    assert (
        m["stage"] == "toy_source"
        and m["id"] == a.id
        and a.path == store.root / "toy_source" / a.id
    )
    assert [f["path"] for f in m["files"]] == ["chunk0.txt", "chunk1.txt", "chunk2.txt"]
    assert all(len(f["sha256"]) == 64 and f["size"] == 4 for f in m["files"])
    assert set(m["versions"]) == {"nerfrl", "python", "torch", "mujoco", "numpy"}
    assert m["metrics"] == {"chunks": 3}
    assert m["wall_time_s"] >= 0 and m["created"] and m["host"]


def test_rerun_calls_no_stage_and_a_change_reruns_only_downstream(
    store: Store, calls: Path
) -> None:
    src, dbl = toy_stages.load("toy_source"), toy_stages.load("toy_double")

    def pipeline(n: int, factor: int) -> str:
        s = src.run(store, SourceConfig(n=n), {}).artifact
        return dbl.run(store, DoubleConfig(factor=factor), {"src": s}).artifact.id

    first = pipeline(3, 2)
    assert [c.split()[0] for c in _calls(calls)] == ["source", "double"]
    assert pipeline(3, 2) == first
    assert len(_calls(calls)) == 2  # nothing ran
    other = pipeline(3, 5)
    assert other != first
    assert [c.split()[0] for c in _calls(calls)] == ["source", "double", "double"]
    assert pipeline(3, 2) == first  # changing back hits the cache again
    assert len(_calls(calls)) == 3


def test_failed_stage_leaves_nothing(store: Store) -> None:
    def boom(out: Path) -> dict:
        (out / "half.bin").write_bytes(b"x")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        store.build("toy_source", 1, {"n": 1}, {}, boom)
    assert store.artifacts() == []
    assert list(store.tmp.iterdir()) == []


@pytest.mark.slow
def test_sigkill_midway_leaves_no_complete_artifact_and_rerun_succeeds(store: Store) -> None:
    proc = _spawn(store.root, n=200, delay=0.02)
    deadline = time.time() + 30
    while time.time() < deadline:
        partial = list(store.tmp.glob("*/chunk3.txt")) if store.tmp.exists() else []
        if partial:
            break
        time.sleep(0.02)
    else:
        proc.kill()
        pytest.fail("the stage never started writing")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert store.artifacts() == []
    assert not (store.root / "toy_source").exists() or not any(
        (store.root / "toy_source").iterdir()
    )
    leftovers = store.leftovers()
    assert len(leftovers) == 1 and (leftovers[0] / "chunk3.txt").exists()
    done = _spawn(store.root, n=200, delay=0.0)
    stdout, stderr = done.communicate(timeout=60)
    assert done.returncode == 0, stderr
    artifact_id_, reused = stdout.split()
    assert reused == "False"
    (a,) = store.artifacts()
    assert a.id == artifact_id_ and store.verify(a) == []


@pytest.mark.slow
def test_two_concurrent_processes_compute_once(store: Store, tmp_path: Path) -> None:
    calls = tmp_path / "concurrent_calls.txt"
    procs = [_spawn(store.root, n=20, delay=0.02, calls=calls) for _ in range(2)]
    results = [p.communicate(timeout=60) for p in procs]
    assert all(p.returncode == 0 for p in procs), [r[1] for r in results]
    ids = {r[0].split()[0] for r in results}
    reused = sorted(r[0].split()[1] for r in results)
    assert len(ids) == 1
    assert reused == ["False", "True"]
    assert len(_calls(calls)) == 1


def test_verify_catches_a_flipped_byte_and_extra_or_missing_files(store: Store) -> None:
    a = toy_stages.load("toy_source").run(store, SourceConfig(n=3), {}).artifact
    assert store.verify(a) == []
    f = a.path / "chunk1.txt"
    data = bytearray(f.read_bytes())
    data[0] ^= 0x01
    f.write_bytes(bytes(data))
    assert store.verify(a) == ["chunk1.txt: sha256 mismatch"]
    (a.path / "chunk2.txt").unlink()
    (a.path / "stray.txt").write_text("?")
    assert store.verify(a) == [
        "chunk1.txt: sha256 mismatch",
        "chunk2.txt: missing",
        "stray.txt: not in manifest",
    ]


def test_prefix_resolution(store: Store) -> None:
    stage = toy_stages.load("toy_source")
    a, b, c = (stage.run(store, SourceConfig(n=1, seed=s), {}).artifact for s in range(3))
    assert len({a.id[:6], b.id[:6], c.id[:6]}) == 3  # deterministic ids: this never flips
    assert store.get(a.id[:6]).id == a.id
    assert store.get(b.id).id == b.id
    assert store.get(c.id[:10].upper()).id == c.id
    with pytest.raises(StoreError, match="malformed"):
        store.get(a.id[:5])
    with pytest.raises(StoreError, match="malformed"):
        store.get("zzzzzzzz")
    missing = next(
        p for p in ("000000", "111111", "222222") if not any(x.id.startswith(p) for x in (a, b, c))
    )
    with pytest.raises(StoreError, match="no artifact"):
        store.get(missing)


def test_ambiguous_prefix_lists_the_matches(store: Store) -> None:
    for id in ("abcdef01" + "0" * 56, "abcdef02" + "0" * 56):
        p = store.root / "toy_source" / id
        p.mkdir(parents=True)
        (p / "manifest.json").write_text("{}")
    with pytest.raises(StoreError, match="ambiguous.*abcdef01.*abcdef02"):
        store.get("abcdef")
    assert store.get("abcdef02").id.startswith("abcdef02")


def test_remove_refuses_while_used_unless_forced(store: Store) -> None:
    s = toy_stages.load("toy_source").run(store, SourceConfig(n=1), {}).artifact
    d = toy_stages.load("toy_double").run(store, DoubleConfig(), {"src": s}).artifact
    with pytest.raises(StoreError, match="input of toy_double"):
        store.remove(s)
    assert store.find("toy_source", s.id) is not None
    store.remove(d)
    store.remove(s)
    assert store.artifacts() == []


def test_newest_picks_the_latest_matching(store: Store) -> None:
    stage = toy_stages.load("toy_source")
    first = stage.run(store, SourceConfig(n=1, seed=1), {}).artifact
    time.sleep(0.01)
    second = stage.run(store, SourceConfig(n=1, seed=2), {}).artifact
    assert store.newest("toy_source").id == second.id
    assert store.newest("toy_source", lambda a: a.manifest["params"]["seed"] == 1).id == first.id
    assert store.newest("toy_double") is None


def test_missing_store_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "nope").check()
