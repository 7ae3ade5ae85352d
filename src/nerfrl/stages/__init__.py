"""Stage registry: one module per CLI stage, each a pure function over artifacts.

A stage module defines ``VERSION`` (bumped when its output changes), ``INPUTS`` (input slot ->
upstream stage), ``SUMMARY`` (parameters shown by ``nerfrl ls``), a frozen dataclass ``Config``
with the paper's defaults, ``PRESETS`` (data, not code paths: an entry may hold a block per env
and, for each field of ``PRESET_KEYS``, a block per value, "decoder=curl"), and
``run(cfg, inputs, out_dir) -> metrics`` (and, optionally, ``check(cfg, inputs)``, which raises
ConfigError before the store changes, and ``RESUMABLE = True``: a killed run's work folder is
handed to the next run of the same id), where ``inputs`` maps each input slot and each
upstream artifact of one ("pretrain.data": the data of the pretrain input) to its directory.
Stage modules import torch and mujoco only inside ``run`` so that the CLI starts fast.
"""

from __future__ import annotations

import dataclasses
import importlib
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Union, get_args, get_origin, get_type_hints

from nerfrl.errors import ConfigError
from nerfrl.store import Artifact, BuildResult, Store

__all__ = [
    "DEFAULT_PRESET",
    "STAGES",
    "ConfigError",
    "Resolved",
    "Stage",
    "load",
    "register",
    "split_params",
]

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

DEFAULT_PRESET = "tiny"
"""The preset a command or experiment file uses when it names none (every stage has it)."""

# Fields that choose *how* a result is computed, never *what* it is: recorded, not hashed.
RUNTIME_FIELDS = frozenset({"device", "workers", "loader", "cache_mb", "max_minutes"})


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
        return self.resolve(preset, env, [("flag", overrides)]).cfg

    def resolve(
        self,
        preset: str | None,
        env: str | None,
        layers: Sequence[tuple[str, Mapping[str, Any]]] = (),
    ) -> Resolved:
        """The config of `preset` (its per-env entry for `env` on top) with `layers` applied in
        order, each (source name, values; None: not given), and which layer set each value."""
        chosen: dict[str, tuple[Any, str]] = {}
        if preset is not None:
            if preset not in self.presets:
                raise ConfigError(
                    f"unknown preset {preset!r} for {self.name}; valid: {', '.join(self.presets)}"
                )
            scopes = [(self.presets[preset], f"preset {preset}")]
            if env is not None and isinstance(scopes[0][0].get(env), Mapping):
                scopes.append((scopes[0][0][env], f"preset {preset}:{env}"))
            for entry, source in scopes:
                chosen |= {k: (v, source) for k, v in entry.items() if not isinstance(v, Mapping)}
            for field in self.preset_keys:  # "decoder=curl" blocks, after the env's
                given = [v[field] for _, v in layers if v.get(field) is not None]
                value = given[-1] if given else chosen.get(field, (self._default(field), ""))[0]
                for entry, source in scopes:
                    block = entry.get(f"{field}={value}")
                    if isinstance(block, Mapping):
                        where = f"{source}:{field}={value}"
                        chosen |= {k: (v, where) for k, v in block.items()}
        for source, values in layers:
            chosen |= {k: (v, source) for k, v in values.items() if v is not None}
        if env is not None and "env" in self.field_names:
            chosen["env"] = (env, "env")
        unknown = set(chosen) - self.field_names
        if unknown:
            name = sorted(unknown)[0]
            raise ConfigError(
                f"{self.name} has no parameter {name!r} (set by "
                f"{chosen[name][1]}); valid: {', '.join(sorted(self.field_names))}"
            )
        hints = get_type_hints(self.config)
        values = {k: typed(f"{self.name}: {k}", v, hints[k], src) for k, (v, src) in chosen.items()}
        return Resolved(self.config(**values), {k: src for k, (_, src) in chosen.items()})

    @property
    def field_names(self) -> set[str]:
        return {f.name for f in dataclasses.fields(self.config)}

    @property
    def preset_keys(self) -> tuple[str, ...]:
        """Fields whose value picks a preset block ("decoder=curl"), from the module's
        PRESET_KEYS."""
        return tuple(getattr(self.module, "PRESET_KEYS", ()))

    def _default(self, field: str) -> Any:
        return next(f.default for f in dataclasses.fields(self.config) if f.name == field)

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


@dataclass(frozen=True)
class Resolved:
    """A built config and, for each field a preset, file or flag set, the layer that set it."""

    cfg: Any
    sources: dict[str, str]

    def lines(self, only_set: bool = False) -> list[str]:
        """`name = value  # source` per field (the Config default's source is "default")."""
        rows = [
            (f.name, getattr(self.cfg, f.name), self.sources.get(f.name, "default"))
            for f in dataclasses.fields(self.cfg)
            if not only_set or f.name in self.sources
        ]
        width = max((len(n) for n, _, _ in rows), default=0)
        return [f"{n:<{width}} = {v!r}  # {src}" for n, v, src in rows]


def typed(where: str, value: Any, hint: Any, source: str = "") -> Any:
    """`value` as the field type `hint` wants it (lists become tuples, ints floats), or a
    ConfigError naming the field, the value, where it came from and the type expected."""
    ok, out = _convert(value, hint)
    if not ok:
        src = f" (from {source})" if source else ""
        raise ConfigError(f"{where} = {value!r}{src} is not {_describe(hint)}")
    return out


def _convert(value: Any, hint: Any) -> tuple[bool, Any]:
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType):
        for a in args:
            ok, out = _convert(value, a)
            if ok:
                return True, out
        return False, None
    if hint is type(None):
        return value is None, None
    if hint is Any:
        return True, value
    if hint is bool:
        return isinstance(value, bool), value
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return ok, float(value) if ok else None
    if hint is str:
        return isinstance(value, str), value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False, None
        elems = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(elems) != len(value):
            return False, None
        pairs = [_convert(v, a) for v, a in zip(value, elems, strict=True)]
        return all(ok for ok, _ in pairs), tuple(out for _, out in pairs)
    return True, value  # a type this checker does not know: the Config's own checks decide


def _describe(hint: Any) -> str:
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin is tuple:
        inner = _describe(args[0])
        return f"a list of {inner.removeprefix('an ').removeprefix('a ')}s"
    names = {
        bool: "true or false",
        int: "an integer",
        float: "a number",
        str: "a string",
        type(None): "none",
    }
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def split_params(cfg: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """(parameters that enter the id, runtime choices that do not). A field named in the
    config's ``LATE_FIELDS`` (added after artifacts existed) enters the id only when it differs
    from its default, so adding a field changes no existing id; the config rebuilds it from
    its default."""
    values = dataclasses.asdict(cfg)
    late = getattr(cfg, "LATE_FIELDS", frozenset())
    defaults = {f.name: f.default for f in dataclasses.fields(cfg)}
    params = {
        k: v
        for k, v in values.items()
        if k not in RUNTIME_FIELDS and not (k in late and v == defaults[k])
    }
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
