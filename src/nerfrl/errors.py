"""The project's own error types and the range checks every stage config runs when it is built.

Only a `UserError` is the user's to fix: the CLI prints its one line and exits 2 before the store
changes. Anything else is a bug: exit 1 and a hint to rerun with --debug."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any


class UserError(Exception):
    """Input the user can fix (a parameter, an id, a file): one line, exit code 2."""


class ConfigError(UserError, ValueError):
    """A parameter that does not fit the stage."""


DEVICES = ("auto", "cpu", "cuda")


def _name(cfg: Any) -> str:
    return type(cfg).__module__.rsplit(".", 1)[-1]


def check_fields(
    cfg: Any,
    *,
    positive: Iterable[str] = (),
    nonnegative: Iterable[str] = (),
    fraction: Iterable[str] = (),
    choices: Mapping[str, Iterable[Any]] | None = None,
) -> None:
    """Raise ConfigError naming the first field out of its range and the valid range:
    `positive` (> 0; every element of a tuple), `nonnegative` (>= 0), `fraction` (in [0, 1]),
    `choices` (one of the listed values); a `checkpoint` is best, last or a number."""
    values = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}

    def bad(name: str, rule: str) -> ConfigError:
        return ConfigError(f"{_name(cfg)}: {name} = {values[name]!r} is invalid; valid: {rule}")

    def each(name: str) -> list[Any]:
        v = values[name]
        return list(v) if isinstance(v, tuple | list) else [v]

    for name in positive:
        if not all(x > 0 for x in each(name)):
            raise bad(name, "> 0")
    for name in nonnegative:
        if not all(x >= 0 for x in each(name)):
            raise bad(name, ">= 0")
    for name in fraction:
        if not 0 <= values[name] <= 1:
            raise bad(name, "0 to 1")
    for name, valid in (choices or {}).items():
        valid = tuple(valid)
        if values[name] not in valid:
            raise bad(name, ", ".join(map(str, valid)))
    if isinstance(values.get("checkpoint"), str):
        c = values["checkpoint"]
        if c not in ("best", "last") and not c.isdigit():
            raise bad("checkpoint", "best, last or a number (an epoch; a step for eval)")
    if "device" in values:
        check_device(values["device"], _name(cfg))


def check_device(device: str, where: str = "device") -> None:
    """auto, cpu, cuda or cuda:N, and CUDA only where this machine has it."""
    kind, _, index = device.partition(":")
    if kind not in DEVICES or (index and (kind != "cuda" or not index.isdigit())):
        raise ConfigError(
            f"{where}: device = {device!r} is invalid; valid: auto, cpu, cuda, cuda:N"
        )
    if kind == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"{where}: device = {device!r}, but this machine has no CUDA "
                "device; valid here: auto, cpu"
            )
        if index and int(index) >= torch.cuda.device_count():
            raise ConfigError(
                f"{where}: device = {device!r}: this machine has "
                f"{torch.cuda.device_count()} CUDA devices"
            )


def parse_res(text: str) -> int | tuple[int, int]:
    """'64' -> 64 (a square side), '150x200' -> (150, 200) (height x width)."""
    parts = text.lower().split("x")
    if len(parts) in (1, 2) and all(p.strip().isdigit() for p in parts):
        sizes = tuple(int(p) for p in parts)
        return sizes[0] if len(sizes) == 1 or sizes[0] == sizes[1] else (sizes[0], sizes[1])
    raise ConfigError(f"res = {text!r} is invalid; valid: a side (64) or height x width (150x200)")


def as_res(value: Any) -> int | tuple[int, int]:
    """A config's resolution in its one form: an int for a square, else (height, width)."""
    if isinstance(value, str):
        return parse_res(value)
    if isinstance(value, list | tuple):
        h, w = (int(v) for v in value)
        return h if h == w else (h, w)
    return int(value)
