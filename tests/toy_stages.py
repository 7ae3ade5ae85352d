"""Test-only stages: tiny, fast, and instrumented so tests can count calls and kill mid-run."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from nerfrl import stages

CALLS_ENV = "NERFRL_TEST_CALLS"


def _record(name: str) -> None:
    """Append one line per stage call to $NERFRL_TEST_CALLS (a spy that works across processes)."""
    if path := os.environ.get(CALLS_ENV):
        with open(path, "a") as f:
            f.write(f"{name} {os.getpid()}\n")


@dataclass(frozen=True)
class SourceConfig:
    n: int = 4
    seed: int = 0
    delay: float = 0.0
    device: str = "cpu"


def run_source(cfg: SourceConfig, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Write n numbered chunk files, sleeping between them (so a test can kill it midway)."""
    _record("source")
    for i in range(cfg.n):
        (out_dir / f"chunk{i}.txt").write_text(f"{cfg.seed}:{i}\n")
        time.sleep(cfg.delay)
    return {"chunks": cfg.n}


@dataclass(frozen=True)
class DoubleConfig:
    factor: int = 2


def run_double(cfg: DoubleConfig, inputs: dict[str, Path], out_dir: Path) -> dict:
    """Read the source's chunks and write them multiplied: a downstream stage."""
    _record("double")
    total = sum(int(p.read_text().split(":")[1]) for p in inputs["src"].glob("chunk*.txt"))
    (out_dir / "total.json").write_text(json.dumps(total * cfg.factor))
    return {"total": total * cfg.factor}


def _module(name: str, config: type, run, inputs: dict[str, str]) -> ModuleType:
    m = ModuleType(f"tests.toy_stages.{name}")
    m.VERSION, m.INPUTS, m.SUMMARY, m.Config, m.PRESETS, m.run = 1, inputs, ("n",), config, {}, run
    return m


SOURCE = _module("toy_source", SourceConfig, run_source, {})
DOUBLE = _module("toy_double", DoubleConfig, run_double, {"src": "toy_source"})


def load(name: str) -> stages.Stage:
    return stages.Stage(name, {"toy_source": SOURCE, "toy_double": DOUBLE}[name])
