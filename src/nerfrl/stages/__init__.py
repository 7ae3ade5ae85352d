"""Stage registry: one module per CLI stage, each a pure function over artifacts.

A stage module defines ``VERSION`` (bumped when its output changes), ``INPUTS`` (input slot ->
upstream stage), ``SUMMARY`` (parameters shown by ``nerfrl ls``), a frozen dataclass ``Config``
with the paper's defaults, ``PRESETS`` (data, not code paths) and
``run(cfg, inputs, out_dir) -> metrics`` (and, optionally, ``check(cfg, inputs)``, which raises
ConfigError before the store changes, and ``RESUMABLE = True``: a killed run's work folder is
handed to the next run of the same id), where ``inputs`` maps each input slot and each
upstream artifact of one ("pretrain.data": the data of the pretrain input) to its directory.
Stage modules import torch and mujoco only inside ``run`` so that the CLI starts fast.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from nerfrl.errors import ConfigError
from nerfrl.store import Artifact, BuildResult, Store

__all__ = ["STAGES", "ConfigError", "Stage", "load", "register", "split_params"]

# One line per stage. A new stage is one new module plus one line here.
STAGES: dict[str, str] = {
    "collect": "nerfrl.stages.collect",
    "pretrain": "nerfrl.stages.pretrain",
    "freeze": "nerfrl.stages.freeze",
    "render": "nerfrl.stages.render",
    "ppo": "nerfrl.stages.ppo",
    "eval": "nerfrl.stages.eval",
    "compare": "nerfrl.stages.compare",
}

# Fields that choose *how* a result is computed, never *what* it is: recorded, not hashed.
RUNTIME_FIELDS = frozenset({"device", "workers", "loader", "cache_mb"})


@dataclass(frozen=True)
class Stage:
    """A loaded stage module, seen through the registry's conventions."""

    name: str
    module: ModuleType

    @property
    def version(self) -> int:
        return int(self.module.VERSION)

    @property
    def config(self) -> type:
        return self.module.Config

    @property
    def inputs(self) -> dict[str, str]:
        return dict(self.module.INPUTS)

    @property
    def summary(self) -> tuple[str, ...]:
        return tuple(getattr(self.module, "SUMMARY", ()))

    @property
    def presets(self) -> dict[str, dict[str, Any]]:
        return dict(getattr(self.module, "PRESETS", {}))

    def make_config(
        self, preset: str | None = None, env: str | None = None, **overrides: Any
    ) -> Any:
        """Defaults, then the preset (per-env entries where the preset has them), then overrides.

        ``None`` overrides mean "not given on the command line" and are dropped.
        """
        values: dict[str, Any] = {}
        if preset is not None:
            if preset not in self.presets:
                raise ConfigError(
                    f"unknown preset {preset!r} for {self.name}; valid: {', '.join(self.presets)}"
                )
            entry = self.presets[preset]
            for key, value in entry.items():
                if isinstance(value, Mapping):  # a per-env block
                    if key == env:
                        values.update(value)
                else:
                    values[key] = value
        values.update({k: v for k, v in overrides.items() if v is not None})
        if env is not None and "env" in self.field_names:
            values["env"] = env
        unknown = set(values) - self.field_names
        if unknown:
            raise ConfigError(f"{self.name} has no parameter {', '.join(sorted(unknown))}")
        return self.config(**values)

    @property
    def field_names(self) -> set[str]:
        return {f.name for f in dataclasses.fields(self.config)}

    def run(
        self,
        store: Store,
        cfg: Any,
        inputs: Mapping[str, Artifact],
        extra: Mapping[str, Any] | None = None,
    ) -> BuildResult:
        """Build (or reuse) the artifact of ``cfg`` over ``inputs`` in ``store``."""
        params, runtime = split_params(cfg)
        paths = {}
        for slot, a in inputs.items():
            paths[slot] = a.path
            paths.update({f"{slot}.{k}": up.path for k, up in store.lineage(a).items()})
        if hasattr(self.module, "check"):  # input-dependent checks, before the store changes
            self.module.check(cfg, paths)
        derived = {"env": params.get("env") or _inherited_env(inputs)}
        return store.build(
            self.name,
            self.version,
            params,
            inputs,
            lambda out: self.module.run(cfg, paths, Path(out)),
            runtime=runtime,
            extra={**derived, **dict(extra or {})},
            resumable=bool(getattr(self.module, "RESUMABLE", False)),
        )


def split_params(cfg: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """(parameters that enter the id, runtime choices that do not)."""
    values = dataclasses.asdict(cfg)
    params = {k: v for k, v in values.items() if k not in RUNTIME_FIELDS}
    runtime = {k: v for k, v in values.items() if k in RUNTIME_FIELDS}
    return params, runtime


def _inherited_env(inputs: Mapping[str, Artifact]) -> str | None:
    for a in inputs.values():
        if env := a.manifest.get("env"):
            return env
    return None


def load(name: str) -> Stage:
    if name not in STAGES:
        raise ConfigError(f"unknown stage {name!r}; valid: {', '.join(STAGES)}")
    return Stage(name, importlib.import_module(STAGES[name]))


def register(name: str, module: ModuleType | str) -> None:
    """Add a stage at run time (plugins, tests)."""
    STAGES[name] = module if isinstance(module, str) else module.__name__
