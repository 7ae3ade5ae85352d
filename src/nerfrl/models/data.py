"""Dataset access: the Zarr group written by `collect`, split, batches. A dataset is held in
memory when it fits, else streamed from Zarr through a bounded cache of decompressed chunks;
both give the same arrays in the same batch order, so the choice never changes a result (it is
not part of any id)."""

from __future__ import annotations

import os
import queue
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr
from torch import Tensor

from nerfrl.errors import ConfigError
from nerfrl.names import LOADERS

STREAMED = ("images", "masks", "perturbed_images", "perturbed_masks")  # the big arrays


@dataclass(frozen=True)
class DataSpec:
    """What an encoder trained on this data expects as input."""

    env: str
    objects: tuple[str, ...]
    views: int
    res: tuple[int, int]
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]]
    perturbed: bool
    n: int


class ChunkCache:
    """Least-recently-used decompressed Zarr chunks, at most `max_bytes` of them (thread-safe:
    the prefetch thread and the report read through one cache)."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.bytes = self.peak_bytes = self.hits = self.misses = 0
        self._chunks: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple[str, int], read: Callable[[], np.ndarray]) -> np.ndarray:
        with self._lock:
            if key in self._chunks:
                self.hits += 1
                self._chunks.move_to_end(key)
                return self._chunks[key]
            self.misses += 1
        block = read()  # outside the lock: decompression releases the GIL
        with self._lock:
            if key not in self._chunks:
                self._chunks[key] = block
                self.bytes += block.nbytes
            while self.bytes > self.max_bytes and len(self._chunks) > 1:
                self.bytes -= self._chunks.popitem(last=False)[1].nbytes
            self.peak_bytes = max(self.peak_bytes, self.bytes)
        return block


class ZarrArray:
    """A Zarr array indexed along samples like the numpy array it stores (an int, a slice or an
    index array first, further axes after), read chunk by chunk through a ChunkCache."""

    def __init__(self, array: Any, name: str, cache: ChunkCache, dtype: Any = None) -> None:
        self.array, self.name, self.cache = array, name, cache
        self.shape: tuple[int, ...] = tuple(array.shape)
        self.dtype = np.dtype(dtype or array.dtype)
        self.chunk = int(array.chunks[0])
        self.nbytes = int(np.prod(self.shape)) * self.dtype.itemsize

    def __len__(self) -> int:
        return self.shape[0]

    def _block(self, k: int) -> np.ndarray:
        c = self.chunk
        return np.asarray(self.array[k * c : (k + 1) * c]).astype(self.dtype, copy=False)

    def __getitem__(self, key: Any) -> np.ndarray:
        rest: tuple = ()
        if isinstance(key, tuple):
            key, rest = key[0], key[1:]
        idx = np.arange(self.shape[0])[key]
        scalar = idx.ndim == 0
        idx = np.atleast_1d(idx)
        out = np.empty((len(idx), *self.shape[1:]), self.dtype)
        chunk_of = idx // self.chunk
        for k in np.unique(chunk_of):
            sel = chunk_of == k
            block = self.cache.get((self.name, int(k)), lambda k=int(k): self._block(k))
            out[sel] = block[idx[sel] - k * self.chunk]
        return out[(0, *rest)] if scalar else out[(slice(None), *rest)]


Array = np.ndarray | ZarrArray


@dataclass(frozen=True)
class Dataset:
    """A collected dataset. Images and masks are numpy arrays in memory or ZarrArrays streamed
    from the store (`load` picks); everything else is small and always in memory."""

    spec: DataSpec
    images: Array  # uint8 [N, V, H, W, 3]
    masks: Array  # bool [N, V, m, H, W]
    cameras: np.ndarray  # float32 [N, V, 3, 4]
    episode: np.ndarray  # int64 [N]
    perturbed_images: Array | None = None
    perturbed_masks: Array | None = None
    perturbed_cameras: np.ndarray | None = None
    keypoints: np.ndarray | None = None  # float32 [N, K, 3] expert keypoints, when collected
    state: np.ndarray | None = None  # float32 [N, S] the env's state vector, when collected
    shape_params: np.ndarray | None = None  # float32 [N, P] each sample's object shapes

    @property
    def streamed(self) -> bool:
        """Images and masks are read from the store as needed."""
        return isinstance(self.images, ZarrArray)

    @property
    def cache(self) -> ChunkCache | None:
        """The chunk cache of a streamed dataset (None in memory)."""
        return self.images.cache if isinstance(self.images, ZarrArray) else None


@dataclass(frozen=True)
class Batch:
    """Float tensors of B samples: images [B, V, H, W, 3] in [0, 1], masks [B, V, m, H, W],
    cameras [B, V, 3, 4]; the perturbed_* views when the dataset has them."""

    images: Tensor
    masks: Tensor
    cameras: Tensor
    perturbed_images: Tensor | None = None
    perturbed_masks: Tensor | None = None
    perturbed_cameras: Tensor | None = None

    def to(self, device: torch.device | str) -> Batch:
        """The same batch on `device`."""
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(self, **{k: v.to(device) for k, v in moved.items() if v is not None})

    @property
    def target(self) -> Tensor:
        """Reconstruction target I o M_tot: [B, V, H, W, 3]."""
        return self.images * self.masks.amax(2)[..., None]


def data_path(artifact: Path) -> Path:
    """The Zarr group inside a collect artifact (or the group itself)."""
    artifact = Path(artifact)
    return artifact / "data.zarr" if (artifact / "data.zarr").exists() else artifact


def read_spec(artifact: Path) -> DataSpec:
    """Group attributes as a DataSpec."""
    a = zarr.open_group(str(data_path(artifact)), mode="r").attrs
    lo, hi = a["workspace"]
    return DataSpec(
        env=str(a["env"]),
        objects=tuple(a["objects"]),
        views=int(a["views"]),
        res=(int(a["res"][0]), int(a["res"][1])),
        workspace=(tuple(map(float, lo)), tuple(map(float, hi))),
        perturbed=bool(a.get("perturbed_views", False)),
        n=int(a["n"]),
    )


def available_memory() -> int:
    """Bytes this machine can still hand out (MemAvailable), or its physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def big_bytes(artifact: Path | zarr.Group) -> int:
    """Uncompressed bytes of a dataset's images and masks (what streaming keeps out of RAM)."""
    g = (
        artifact
        if isinstance(artifact, zarr.Group)
        else zarr.open_group(str(data_path(artifact)), mode="r")
    )
    return sum(int(np.prod(g[k].shape)) * np.dtype(g[k].dtype).itemsize for k in STREAMED if k in g)


def choose_loader(loader: str, nbytes: int) -> str:
    """'auto' holds a dataset in memory when it takes at most half the available memory."""
    if loader not in LOADERS:
        raise ConfigError(f"loader {loader!r} unknown; valid: {', '.join(LOADERS)}")
    if loader != "auto":
        return loader
    return "memory" if nbytes <= available_memory() // 2 else "stream"


def load(artifact: Path, loader: str = "auto", cache_mb: float = 1024) -> Dataset:
    """Open a dataset: 'memory' reads it whole, 'stream' leaves images and masks in Zarr behind a
    `cache_mb` chunk cache, 'auto' chooses from its size and the free memory."""
    g = zarr.open_group(str(data_path(artifact)), mode="r")
    spec = read_spec(artifact)
    how = choose_loader(loader, big_bytes(g))
    cache = ChunkCache(int(cache_mb * 2**20))

    def big(k: str, dtype: Any = None) -> Array:
        if how == "stream":
            return ZarrArray(g[k], k, cache, dtype)
        return np.asarray(g[k][:]).astype(dtype or g[k].dtype, copy=False)

    extra: dict[str, Any] = {}
    if spec.perturbed and "perturbed_images" in g:
        extra = {
            "perturbed_images": big("perturbed_images"),
            "perturbed_masks": big("perturbed_masks", bool),
            "perturbed_cameras": np.asarray(g["perturbed_cameras"][:]),
        }
    return Dataset(
        spec=spec,
        images=big("images"),
        masks=big("masks", bool),
        cameras=np.asarray(g["cameras"][:], dtype=np.float32),
        episode=np.asarray(g["episode"][:], dtype=np.int64),
        keypoints=np.asarray(g["keypoints"][:], dtype=np.float32) if "keypoints" in g else None,
        state=np.asarray(g["state"][:], dtype=np.float32) if "state" in g else None,
        shape_params=np.asarray(g["shape_params"][:]) if "shape_params" in g else None,
        **extra,
    )


def split(episode: np.ndarray, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/val sample indices split by episode, so near-identical consecutive frames of
    one trajectory never land on both sides. Keeps >= 1 episode in each side when possible."""
    eps = np.unique(episode)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(eps)
    n_val = min(max(1, round(len(eps) * val_fraction)), len(eps) - 1) if len(eps) > 1 else 0
    val_eps = perm[:n_val]
    is_val = np.isin(episode, val_eps)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def epoch_batches(indices: np.ndarray, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Shuffled batches covering every index once (the last one may be smaller)."""
    perm = rng.permutation(indices)
    return [perm[i : i + batch] for i in range(0, len(perm), batch)]


def prefetch(
    items: Iterable[np.ndarray], make: Callable[[np.ndarray], Any], depth: int = 2
) -> Iterator[tuple[np.ndarray, Any]]:
    """(idx, make(idx)) for each idx of `items`, made up to `depth` ahead in a background thread
    (reading a streamed batch overlaps the training step). Same order, same values as a loop."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def work() -> None:
        try:
            for idx in items:
                if stop.is_set():
                    return
                q.put((idx, make(idx)))
            q.put(end)
        except BaseException as e:  # handed to the consumer, raised there
            q.put(e)

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    try:
        while (item := q.get()) is not end:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get(timeout=0.05)
            except queue.Empty:
                pass


def _t(x: np.ndarray | None, device: torch.device, scale: float | None = None) -> Tensor | None:
    if x is None:
        return None
    t = torch.from_numpy(np.ascontiguousarray(x)).to(device)
    return t.float() / scale if scale else t.float()


def to_batch(ds: Dataset, idx: np.ndarray, device: torch.device | str = "cpu") -> Batch:
    """Samples `idx` as float tensors on `device`."""
    dev = torch.device(device)
    pert = ds.perturbed_images is not None
    return Batch(
        images=_t(ds.images[idx], dev, 255.0),
        masks=_t(ds.masks[idx], dev),
        cameras=_t(ds.cameras[idx], dev),
        perturbed_images=_t(ds.perturbed_images[idx], dev, 255.0) if pert else None,
        perturbed_masks=_t(ds.perturbed_masks[idx], dev) if pert else None,
        perturbed_cameras=_t(ds.perturbed_cameras[idx], dev) if pert else None,
    )
