"""Where a stage computes: the torch device a config names and the threads it may use."""

from __future__ import annotations

import os

import torch

from nerfrl.errors import check_device


def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available, else cpu; a device this machine lacks is a ConfigError."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    check_device(device)
    return torch.device(device)


def set_threads() -> None:
    """Never more threads than the cores this process may run on (nor than already set: on a
    busy shared machine one thread is often faster than two spinning OpenMP workers)."""
    torch.set_num_threads(max(1, min(len(os.sched_getaffinity(0)), torch.get_num_threads())))
