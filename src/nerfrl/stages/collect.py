"""collect: the offline multi-view dataset the state representations are trained on.

No trained policy is needed (paper Sec. 4.1, App. D): mug configurations are sampled uniformly
(kept where mug and hook don't collide), the pusher moves in random directions biased towards the
box, and the door's end-effector moves in random planar directions from random configurations.

The n samples are cut into fixed-size shards, each with its own seed derived from (seed, shard),
so the data does not depend on how many worker processes render them.

`shapes` collects one side of the env's held-out shape region (`in_test_region`): "train" for
encoders that must never see the test shapes, "test" to score them there; "all" (the default) is
the dataset as it was before the split existed, the same bytes under the same id.
"""

from __future__ import annotations

import multiprocessing
import queue
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from itertools import chain
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from nerfrl.errors import ConfigError, as_res, check_fields
from nerfrl.names import ENV_NAMES, SHAPE_SPLITS

if TYPE_CHECKING:
    import numpy as np

VERSION = 3  # bumped whenever one config would now build a different artifact
INPUTS: dict[str, str] = {}
RESUMABLE = True  # finished shards of a killed run are reused by the next run of the same id
SUMMARY = ("env", "n", "views", "res", "seed", "shapes")
SHARD = 64  # samples per shard: fixes the data layout independently of `workers`
CHUNK = 16  # samples per zarr chunk (divides SHARD, so shards write whole chunks)


@dataclass(frozen=True)
class Config:
    """Dataset parameters; `workers` only decides how fast it is made (not part of the id)."""

    env: str = "push"  # environment: mug, push, door or door-parts
    n: int = 200  # samples (scene configurations) to render
    views: int = 4  # camera views per sample
    res: int | tuple[int, int] = 64  # image side in pixels, or (height, width): --res 150x200
    seed: int = 0  # seeds every shard's scenes and actions
    single_shape: bool = False  # one fixed object shape (the paper's single-shape variants)
    perturbed_views: bool = False  # also V perturbed views per sample (Multi-CURL's pairs)
    shapes: str = "all"  # train, test (the env's held-out shape region) or all shapes
    workers: int = 2  # worker processes (not part of the id: the bytes do not depend on it)

    LATE_FIELDS: ClassVar[frozenset[str]] = frozenset({"shapes"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "res", as_res(self.res))  # square: an int, so old ids stay
        check_fields(
            self,
            positive=("n", "views", "res", "workers"),
            nonnegative=("seed",),
            choices={"env": ENV_NAMES, "shapes": SHAPE_SPLITS},
        )
        if self.single_shape and self.shapes != "all":
            raise ConfigError(
                f"collect: shapes = {self.shapes!r} splits the shapes of the multi-shape env; "
                "single_shape has one shape: use shapes = all"
            )

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return (self.res, self.res) if isinstance(self.res, int) else self.res


# Paper sizes: 10,000 mug and 50,000 door configurations (App. D); the pushing data set of the
# compositional-NeRF preprint is not sized in the paper, 50,000 like door.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {"mug": {"n": 32}, "push": {"n": 32}, "door": {"n": 32}, "door-parts": {"n": 32}},
    # about what the `cpu` pretrain preset's step budget sees (door: ~5 epochs of 12 scenes a
    # step), with room to hold out a few hundred episodes for the representation report
    "cpu": {
        "mug": {"n": 4000},
        "push": {"n": 8000},
        "door": {"n": 8000},
        "door-parts": {"n": 8000},
    },
    # the authors' renders: 180 x 180 (mug), 150 x 200 (push, door)
    "paper": {
        "mug": {"n": 10000, "res": 180},
        "push": {"n": 50000, "res": (150, 200)},
        "door": {"n": 50000, "res": (150, 200)},
        "door-parts": {"n": 50000, "res": (150, 200)},
    },
}


Job = tuple[dict[str, Any], int, int]  # (config as a dict, shard index, samples)


def make_env(cfg: Config):
    """The environment a collect of `cfg` renders its samples with."""
    from nerfrl.envs import make

    return make(
        cfg.env,
        views=cfg.views,
        res=cfg.res,
        single_shape=cfg.single_shape,
        perturbed_views=cfg.perturbed_views,
        shapes=cfg.shapes,
    ).unwrapped


def shard(job: Job) -> dict[str, np.ndarray]:
    """Collect `count` samples of shard `index` (runs in a worker process)."""
    import numpy as np

    from nerfrl.envs.offline import SAMPLERS

    cfg_dict, index, count = job
    cfg = Config(**cfg_dict)
    env = make_env(cfg)
    rng = np.random.default_rng([cfg.seed, index])
    env.reset(seed=int(rng.integers(2**31)))
    rows: dict[str, list[np.ndarray]] = {}
    v = cfg.views
    for episode, step in SAMPLERS[cfg.env](env, rng, count):
        obs = env._obs()
        row = {
            "images": obs["images"][:v],
            "masks": obs["masks"][:v],
            "cameras": obs["cameras"][:v],
            "keypoints": obs["keypoints"],
            "state": obs["state"],
            "shape_params": env.shape_params.astype(np.float32),
            "episode": np.int64(episode),
            "step": np.int64(step),
            "success": np.bool_(env._success()),
        }
        if cfg.perturbed_views:
            row |= {
                "perturbed_images": obs["images"][v:],
                "perturbed_masks": obs["masks"][v:],
                "perturbed_cameras": obs["cameras"][v:],
            }
        for k, x in row.items():
            rows.setdefault(k, []).append(np.asarray(x))
    env.close()
    return {k: np.stack(x) for k, x in rows.items()}


def _jobs(cfg: Config) -> list[Job]:
    return [
        (asdict(cfg), i, min(SHARD, cfg.n - start))
        for i, start in enumerate(range(0, cfg.n, SHARD))
    ]


def _worker(jobs: list[Job], todo: Any, done: Any) -> None:
    """A worker process: render the shards whose indices it takes from `todo` into `done`."""
    import traceback

    while (i := todo.get()) is not None:
        try:
            done.put((i, shard(jobs[i])))
        except Exception:  # handed to the parent, which raises it
            done.put((i, traceback.format_exc()))


def _shards(jobs: list[Job], workers: int, indices: list[int]) -> Iterator[tuple[int, dict]]:
    """(index, shard) of the shards `indices`, in the order they finish. The parent renders
    shards too while the `workers - 1` spawned processes start up (their imports are slow: a
    parent that only waited for them idled, and two workers barely beat one on small datasets;
    docs/speed.md has the speed-up now)."""
    helpers = min(workers, len(indices)) - 1
    if helpers < 1:
        yield from ((i, shard(jobs[i])) for i in indices)
        return
    ctx = multiprocessing.get_context("spawn")
    todo, done = ctx.Queue(), ctx.Queue()
    for i in indices:
        todo.put(i)
    for _ in range(helpers):
        todo.put(None)
    procs = [
        ctx.Process(target=_worker, args=(jobs, todo, done), daemon=True) for _ in range(helpers)
    ]
    for proc in procs:
        proc.start()
    pending = len(indices)
    try:
        while pending:
            try:
                i, rows = done.get_nowait()
            except queue.Empty:  # nothing finished: render the next shard here
                try:
                    i = todo.get_nowait()
                except queue.Empty:
                    i = None
                else:
                    if i is None:
                        todo.put(None)  # a worker's stop signal: leave it to the worker
                if i is None:  # every shard is taken: wait for the workers'
                    i, rows = done.get()
                else:
                    rows = shard(jobs[i])
            if isinstance(rows, str):
                raise RuntimeError(f"collect worker failed on shard {i}:\n{rows}")
            pending -= 1
            yield i, rows
    finally:
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()


def _finished(cache: Path, jobs: list[Job]) -> Iterator[tuple[int, dict]]:
    """The shards a killed run of this id left complete in `cache`."""
    import numpy as np

    for i in range(len(jobs)):
        path = cache / f"shard_{i:05d}.npz"
        if path.is_file():
            with np.load(path) as f:
                yield i, {k: f[k] for k in f.files}


def _kept(shards: Iterator[tuple[int, dict]], cache: Path) -> Iterator[tuple[int, dict]]:
    """Each finished shard, saved first where a rerun finds it (written whole, then renamed)."""
    import numpy as np

    for i, shard in shards:
        part = cache / f"shard_{i:05d}.part.npz"
        np.savez(part, **shard)
        part.replace(cache / f"shard_{i:05d}.npz")
        yield i, shard


def run(cfg: Config, inputs: dict[str, Path], out_dir: Path) -> dict[str, float | int | str]:
    """Write out_dir/data.zarr (contract schema); returns throughput and content metrics.

    Every finished shard is also kept in out_dir/shards until the dataset is complete: the store
    hands a killed run's folder to the next run of the same id, which renders only the rest."""
    import shutil

    import numpy as np
    import zarr

    from nerfrl.envs import ENVS
    from nerfrl.envs.scene import CONVENTION
    from nerfrl.progress import progress_bar

    cls = ENVS[cfg.env]
    group = zarr.open_group(str(Path(out_dir) / "data.zarr"), mode="w", zarr_format=3)
    arrays: dict[str, Any] = {}
    jobs = _jobs(cfg)
    cache = Path(out_dir) / "shards"
    cache.mkdir(exist_ok=True)
    reused = dict(_finished(cache, jobs))
    todo = [i for i in range(len(jobs)) if i not in reused]
    t0 = time.perf_counter()
    successes = 0
    shapes: set[bytes] = set()
    episode_of: dict[int, np.ndarray] = {}  # renumbered in shard order once all are in
    with progress_bar(transient=True) as progress:
        task = progress.add_task(f"collect {cfg.env}", total=cfg.n)
        for i, shard in chain(reused.items(), _kept(_shards(jobs, cfg.workers, todo), cache)):
            offset = i * SHARD
            count = len(shard["step"])
            episode_of[i] = shard.pop("episode")
            successes += int(shard.pop("success").sum())
            shapes.update(row.tobytes() for row in shard["shape_params"])
            for k, x in shard.items():
                if k not in arrays:
                    arrays[k] = group.create_array(
                        k, shape=(cfg.n, *x.shape[1:]), dtype=x.dtype, chunks=(CHUNK, *x.shape[1:])
                    )
                arrays[k][offset : offset + count] = x
            progress.update(task, advance=count)
    episodes, numbered = 0, []
    for i in range(len(jobs)):
        numbered.append(episode_of[i] + episodes)
        episodes = int(numbered[-1].max()) + 1
    group.create_array("episode", data=np.concatenate(numbered), chunks=(CHUNK,))
    shutil.rmtree(cache)
    seconds = time.perf_counter() - t0
    attrs = {
        "env": cfg.env,
        "objects": list(cls.objects),
        "views": cfg.views,
        "res": list(cfg.size),
        "camera_names": [f"view{i}" for i in range(cfg.views)],
        "convention": CONVENTION,
        "workspace": [list(w) for w in cls.workspace],
        "single_shape": cfg.single_shape,
        "seed": cfg.seed,
        "n": cfg.n,
        "perturbed_views": cfg.perturbed_views,
    }
    if cfg.shapes != "all":  # a split only: an `all` dataset's attrs stay as they were before
        attrs["shapes"] = cfg.shapes
    group.attrs.update(attrs)
    rendered = cfg.n - sum(len(s["step"]) for s in reused.values())
    return {
        "n": cfg.n,
        "seconds": round(seconds, 3),
        "obs_per_s": round(rendered / seconds, 2),
        "episodes": episodes,
        "shapes": len(shapes),
        "success_fraction": successes / cfg.n,
        "shards": len(jobs),
        "shards_reused": len(reused),
    }
