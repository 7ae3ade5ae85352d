"""Content-addressed artifact store.

An artifact is a directory ``<root>/<stage>/<id>/`` holding a stage's payload and ``manifest.json``.
Its id is the sha256 of canonical JSON of (stage, code version, parameters, input ids): no time,
path or host enters it, so the same computation always lands in the same place and is reused.

Publication is atomic: a stage writes into ``<root>/.tmp/<id>-<random>/`` and the directory is
renamed into place only once its manifest is written. A directory under ``<root>/<stage>/`` is
therefore always complete; a killed stage leaves only a ``.tmp`` leftover that ``gc`` removes.
Concurrent builders of the same id serialise on an ``fcntl`` lock, so one computes and the others
reuse its result.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
import secrets
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from nerfrl.errors import UserError
from nerfrl.names import ENV_REVISIONS

STORE_ENV = "NERFRL_STORE"
DEFAULT_ROOT = Path("artifacts")
MANIFEST = "manifest.json"
MIN_PREFIX = 6
RESUME_SUFFIX = "-resume"
"""A resumable build's work folder is ``.tmp/<id>-resume`` (`resume_folder`)."""
RESUME_STATUS = "resume.json"
"""In a resumable work folder: how far the killed build got, {"step": n, "of": total}."""
_HEX = set("0123456789abcdef")


class StoreError(UserError):
    """A problem the user can fix (bad id, missing store, corrupt manifest): exit code 2."""


def canonical_json(obj: Any) -> str:
    """The one serialisation that enters ids: sorted keys, no whitespace, tuples as lists."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def artifact_id(
    stage: str, version: int, params: Mapping[str, Any], inputs: Mapping[str, str]
) -> str:
    """sha256 hex of the stage, its code version, its parameters and its inputs' ids (and the
    revision of the environment a `env` parameter names, where it has one)."""
    key = {"stage": stage, "version": version, "params": dict(params), "inputs": dict(inputs)}
    if revision := ENV_REVISIONS.get(params.get("env")):  # type: ignore[arg-type]
        key["env_revision"] = revision
    return hashlib.sha256(canonical_json(key).encode()).hexdigest()


def portable_argv(argv: list[str]) -> list[str]:
    """The command line with absolute paths cut to their last part: an artifact names no
    place on the machine that built it."""
    return [Path(a).name if os.path.isabs(a) else a for a in argv]


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolve_root(path: str | Path | None = None) -> Path:
    """``--store`` wins, then ``$NERFRL_STORE``, then ``./artifacts``."""
    if path is None:
        path = os.environ.get(STORE_ENV) or DEFAULT_ROOT
    return Path(path).expanduser().absolute()


def open_store(path: str | Path | None = None, writable: bool = False) -> Store:
    """The store ``resolve_root`` names, checked. The default ``./artifacts`` is created on
    first use (as DVC creates its cache); a store named by ``--store`` or ``$NERFRL_STORE``
    must exist, since a missing one is more likely a typo than a wish for a new store."""
    store = Store(resolve_root(path))
    if path is None and not os.environ.get(STORE_ENV) and not store.root.exists():
        store.root.mkdir(parents=True)
    store.check(writable=writable)
    return store


def _versions() -> dict[str, str]:
    """Package versions read from metadata, so recording them imports nothing heavy."""
    out = {"python": platform.python_version()}
    for name in ("nerfrl", "torch", "mujoco", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


@dataclass(frozen=True)
class Artifact:
    """A complete artifact on disk."""

    stage: str
    id: str
    path: Path

    @property
    def manifest(self) -> dict[str, Any]:
        return read_manifest(self.path)

    @property
    def short(self) -> str:
        return self.id[:12]


def read_manifest(path: Path) -> dict[str, Any]:
    file = path / MANIFEST
    try:
        return json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise StoreError(f"manifest {file} is not valid JSON ({e.msg} at line {e.lineno})") from e
    except OSError as e:
        raise StoreError(f"cannot read manifest {file}: {e.strerror}") from e


@dataclass(frozen=True)
class BuildResult:
    artifact: Artifact
    reused: bool


class Store:
    """The artifact store rooted at one directory."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    # ---- checks -------------------------------------------------------------------------------
    def check(self, writable: bool = False) -> None:
        """Fail with one clear line when the store is missing (or, if asked, unwritable)."""
        if not self.root.is_dir():
            raise StoreError(
                f"store {self.root} does not exist: create it, or pass --store PATH "
                f"or set {STORE_ENV}"
            )
        if writable and not os.access(self.root, os.W_OK | os.X_OK):
            raise StoreError(f"store {self.root} is not writable")

    @property
    def tmp(self) -> Path:
        return self.root / ".tmp"

    @property
    def locks(self) -> Path:
        return self.root / ".locks"

    # ---- lookup -------------------------------------------------------------------------------
    def path(self, stage: str, id: str) -> Path:
        return self.root / stage / id

    def find(self, stage: str, id: str) -> Artifact | None:
        p = self.path(stage, id)
        return Artifact(stage, id, p) if (p / MANIFEST).is_file() else None

    def artifacts(self, stage: str | None = None) -> list[Artifact]:
        """Every complete artifact (optionally of one stage), oldest first."""
        if not self.root.is_dir():
            return []
        stages = (
            [stage]
            if stage
            else sorted(
                d.name for d in self.root.iterdir() if d.is_dir() and not d.name.startswith(".")
            )
        )
        found = []
        for s in stages:
            d = self.root / s
            if not d.is_dir():
                continue
            for a in d.iterdir():
                if (a / MANIFEST).is_file():
                    found.append(Artifact(s, a.name, a))
        return sorted(found, key=lambda a: ((a.path / MANIFEST).stat().st_mtime, a.id))

    def get(self, ref: str) -> Artifact:
        """Resolve a full id or a unique prefix of at least six hex characters."""
        ref = ref.strip().lower()
        if len(ref) < MIN_PREFIX or not set(ref) <= _HEX or len(ref) > 64:
            raise StoreError(
                f"malformed artifact id {ref!r}: give {MIN_PREFIX} to 64 hex characters"
            )
        matches = [a for a in self.artifacts() if a.id.startswith(ref)]
        if not matches:
            raise StoreError(f"no artifact {ref!r} in store {self.root} (see `nerfrl ls`)")
        if len(matches) > 1:
            listed = ", ".join(f"{a.stage}/{a.short}" for a in matches)
            raise StoreError(f"ambiguous id prefix {ref!r} matches {len(matches)}: {listed}")
        return matches[0]

    def newest(
        self, stage: str, where: Callable[[Artifact], bool] | None = None
    ) -> Artifact | None:
        candidates = [a for a in self.artifacts(stage) if where is None or where(a)]
        return candidates[-1] if candidates else None

    def find_id(self, id: str) -> Artifact | None:
        """The complete artifact with this full id, whatever its stage."""
        if not self.root.is_dir():
            return None
        for d in sorted(self.root.iterdir()):
            if d.is_dir() and not d.name.startswith(".") and (a := self.find(d.name, id)):
                return a
        return None

    def lineage(self, artifact: Artifact) -> dict[str, Artifact]:
        """Every upstream artifact, named by its path of input slots ("pretrain.data" is the
        data of the pretrain input). Artifacts name their inputs by id only, so a store can be
        moved or mounted elsewhere and stages still find what they descend from."""
        out: dict[str, Artifact] = {}
        for slot, id in artifact.manifest.get("inputs", {}).items():
            up = self.find_id(id)
            if up is None:
                raise StoreError(
                    f"{artifact.stage}/{artifact.short} descends from {slot} "
                    f"{id[:12]}, which is not in store {self.root}"
                )
            out[slot] = up
            out.update({f"{slot}.{k}": a for k, a in self.lineage(up).items()})
        return out

    def dependents(self, artifact: Artifact) -> list[Artifact]:
        """Artifacts that name this one among their inputs."""
        return [a for a in self.artifacts() if artifact.id in a.manifest.get("inputs", {}).values()]

    # ---- building -----------------------------------------------------------------------------
    @contextmanager
    def lock(self, id: str) -> Iterator[None]:
        """Exclusive per-id lock; the kernel drops it when its holder dies."""
        self.locks.mkdir(parents=True, exist_ok=True)
        with (self.locks / f"{id}.lock").open("a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def building(self, id: str) -> bool:
        """Whether another process (or another open of the lock here) is building `id` now."""
        path = self.locks / f"{id}.lock"
        return path.exists() and not _lock_is_free(path)

    def build(
        self,
        stage: str,
        version: int,
        params: Mapping[str, Any],
        inputs: Mapping[str, Artifact],
        fn: Callable[[Path], Mapping[str, Any]],
        runtime: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
        resumable: bool = False,
    ) -> BuildResult:
        """Return the artifact for this computation, running ``fn(tmp_dir)`` only if it is absent.

        ``runtime`` (device, workers, ...) is recorded but, by design, not part of the id;
        ``extra`` adds top-level manifest fields (e.g. the env an artifact descends from).
        ``resumable``: the work folder is ``.tmp/<id>-resume`` and survives a failed or killed
        build, so the next build of the same id finds the finished part of its work there (the
        stage decides what it may reuse); ``gc`` clears it once nobody builds that id.
        """
        input_ids = {slot: a.id for slot, a in inputs.items()}
        id = artifact_id(stage, version, params, input_ids)
        if (done := self.find(stage, id)) is not None:
            return BuildResult(done, True)
        self.check(writable=True)
        with self.lock(id):
            if (done := self.find(stage, id)) is not None:
                return BuildResult(done, True)
            self.tmp.mkdir(parents=True, exist_ok=True)
            fresh = self.tmp / f"{id}-{secrets.token_hex(4)}"
            work = self.resume_folder(id) if resumable else fresh
            work.mkdir(exist_ok=resumable)
            (work / ".owner").write_text(
                canonical_json({"pid": os.getpid(), "host": socket.gethostname()})
            )
            try:
                start = time.time()
                metrics = dict(fn(work) or {})
                wall = time.time() - start
                (work / ".owner").unlink()
                manifest = {
                    "stage": stage,
                    "id": id,
                    "version": version,
                    "params": dict(params),
                    "inputs": input_ids,
                    "runtime": dict(runtime or {}),
                    **dict(extra or {}),
                    "files": _hash_files(work),
                    "versions": _versions(),
                    "created": datetime.now(UTC).isoformat(timespec="seconds"),
                    "wall_time_s": round(wall, 3),
                    "host": socket.gethostname(),
                    "argv": portable_argv(sys.argv),
                    "metrics": metrics,
                }
                _write_durable(work / MANIFEST, json.dumps(manifest, indent=2, default=str))
                final = self.path(stage, id)
                final.parent.mkdir(parents=True, exist_ok=True)
                os.rename(work, final)
                _fsync_dir(final.parent)
            except BaseException:
                if not resumable:
                    shutil.rmtree(work, ignore_errors=True)
                raise
        return BuildResult(Artifact(stage, id, final), False)

    # ---- maintenance ----------------------------------------------------------------------------
    def verify(self, artifact: Artifact) -> list[str]:
        """Re-hash every payload file; return a line per missing, changed or unlisted file."""
        problems = []
        listed = {f["path"]: f for f in artifact.manifest.get("files", [])}
        for rel, f in listed.items():
            p = artifact.path / rel
            if not p.is_file():
                problems.append(f"{rel}: missing")
            elif p.stat().st_size != f["size"]:
                problems.append(f"{rel}: size {p.stat().st_size} != {f['size']}")
            elif file_sha256(p) != f["sha256"]:
                problems.append(f"{rel}: sha256 mismatch")
        for rel in sorted(
            {f["path"] for f in _hash_files(artifact.path, hash=False)} - set(listed)
        ):
            problems.append(f"{rel}: not in manifest")
        return problems

    def remove(self, artifact: Artifact, force: bool = False) -> None:
        users = self.dependents(artifact)
        if users and not force:
            listed = ", ".join(f"{a.stage}/{a.short}" for a in users)
            raise StoreError(
                f"{artifact.stage}/{artifact.short} is an input of {listed}; pass --force to remove"
            )
        # Rename first so a crash mid-delete never leaves a half-deleted "complete" artifact.
        self.tmp.mkdir(parents=True, exist_ok=True)
        doomed = self.tmp / f"{artifact.id}-rm{secrets.token_hex(4)}"
        os.rename(artifact.path, doomed)
        shutil.rmtree(doomed)

    def resume_folder(self, id: str) -> Path:
        """The work folder of a resumable build of `id`, which outlives a killed build."""
        return self.tmp / f"{id}{RESUME_SUFFIX}"

    def resume_status(self, id: str) -> dict[str, int] | None:
        """How far a killed resumable build of `id` got (its work folder's RESUME_STATUS)."""
        path = self.resume_folder(id) / RESUME_STATUS
        try:
            return {k: int(v) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError, AttributeError):
            return None

    def leftovers(self) -> list[Path]:
        """``.tmp`` directories whose builder is gone (nobody holds their id's lock)."""
        if not self.tmp.is_dir():
            return []
        dead = []
        for d in sorted(self.tmp.iterdir()):
            id = d.name.split("-")[0]
            lock = self.locks / f"{id}.lock"
            if "-rm" in d.name or not lock.exists() or _lock_is_free(lock):
                dead.append(d)
        return dead


def _lock_is_free(lock: Path) -> bool:
    with lock.open("a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(f, fcntl.LOCK_UN)
        return True


def _hash_files(root: Path, hash: bool = True) -> list[dict[str, Any]]:
    files = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and not (p.parent == root and p.name == MANIFEST):
            rel = p.relative_to(root).as_posix()
            entry: dict[str, Any] = {"path": rel, "size": p.stat().st_size}
            if hash:
                entry["sha256"] = file_sha256(p)
            files.append(entry)
    return files


def _write_durable(path: Path, text: str) -> None:
    with path.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
