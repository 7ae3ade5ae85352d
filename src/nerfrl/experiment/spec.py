"""What an experiment file may say: its keys, their types, and the checks that make a bad file
one clear error before anything runs."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nerfrl import stages
from nerfrl.names import ENV_NAMES, METHODS, SHAPE_SPLITS
from nerfrl.stages import DEFAULT_PRESET, ConfigError, typed

STAGE_SECTIONS = ("collect", "pretrain", "freeze", "render", "ppo", "eval", "compare")
TOP_KEYS: dict[str, Any] = {
    "name": str,
    "envs": tuple[str, ...],
    "methods": tuple[str, ...],
    "seeds": tuple[int, ...],
    "preset": str,
    "checkpoints": tuple[str | int, ...],
    "mask_perturb": tuple[str, ...],
    "eval_shapes": tuple[str, ...],
    "curve_shapes": tuple[str, ...],
    "note": str,
}
"""The experiment file's top-level keys and the type of each."""
TABLES: dict[str, dict[str, Any]] = {
    "probe_data": {"n": int, "seed": int, "shapes": str},
    "publish": {"out": str, "curves": tuple[str, ...]},
}
"""Top-level tables that are not stages, with their keys' types: `[probe_data]` (a dataset of
its own, collected with these parameters, on which every encoder's probes are also scored) and
`[publish]` (where `nerfrl run` writes the study's curve file, tables and figures, and the
curve files of earlier stores it pools with; paths relative to the folder nerfrl runs in)."""
PER_METHOD = ("pretrain", "freeze", "render", "ppo")  # stages whose nodes belong to one method


@dataclass(frozen=True)
class Experiment:
    """What an experiment file says. Per-stage tables override the preset; a table inside one
    named after a method (`[ppo.keypoints]`) overrides it again for that method's nodes."""

    name: str
    envs: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    preset: str = DEFAULT_PRESET
    checkpoints: tuple[str, ...] = ("best",)
    mask_perturb: tuple[str, ...] = ()
    eval_shapes: tuple[str, ...] = ()
    """Each ppo run's best checkpoint is also evaluated on each of these shape splits."""
    curve_shapes: tuple[str, ...] = ()
    """Each ppo run's every checkpoint is also evaluated on each of these shape splits: their
    learning curves beside the training-time one (which is on the shapes PPO trains on)."""
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    probe_data: Mapping[str, Any] = field(default_factory=dict)
    publish_out: str | None = None
    curves: tuple[str, ...] = ()
    """Curve files of earlier stores to pool (glob patterns): where two hold a run of the same
    env, method and seed, the one listed later (within a pattern, by name) is kept, and this
    store's runs replace theirs."""
    note: str = ""
    """Printed under the results (the demo: where the full study's numbers are)."""

    @classmethod
    def load(cls, path: Path) -> Experiment:
        try:
            raw = tomllib.loads(Path(path).read_text())
        except OSError as e:
            raise ConfigError(f"cannot read experiment file {path}: {e.strerror}") from e
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"experiment file {path} is not valid TOML: {e}") from e
        try:
            return cls.from_dict(raw, default_name=Path(path).stem)
        except ConfigError as e:
            raise ConfigError(f"experiment file {path}: {e}") from e

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], default_name: str = "experiment") -> Experiment:
        known = set(TOP_KEYS) | set(STAGE_SECTIONS) | set(TABLES)
        unknown = set(raw) - known
        if unknown:
            raise ConfigError(
                f"unknown key {sorted(unknown)[0]!r}; valid: {', '.join(sorted(known))}"
            )
        top = {k: typed(k, raw[k], TOP_KEYS[k]) for k in TOP_KEYS if k in raw}
        for k in (*STAGE_SECTIONS, *TABLES):
            if k in raw and not isinstance(raw[k], Mapping):
                raise ConfigError(f"{k} = {raw[k]!r} is not a table; write it as [{k}]")
        tables = {k: _table(k, raw.get(k, {})) for k in TABLES}
        exp = cls(
            name=top.get("name", default_name),
            envs=top.get("envs", ()),
            methods=top.get("methods", ()),
            seeds=top.get("seeds", (0,)),
            preset=top.get("preset", DEFAULT_PRESET),
            checkpoints=tuple(str(c) for c in top.get("checkpoints", ("best",))),
            mask_perturb=top.get("mask_perturb", ()),
            eval_shapes=top.get("eval_shapes", ()),
            curve_shapes=top.get("curve_shapes", ()),
            note=top.get("note", ""),
            overrides={k: dict(raw[k]) for k in STAGE_SECTIONS if k in raw},
            probe_data=tables["probe_data"],
            publish_out=tables["publish"].get("out"),
            curves=tables["publish"].get("curves", ()),
        )
        for env in exp.envs:
            if env not in ENV_NAMES:
                raise ConfigError(f"envs: unknown env {env!r}; valid: {', '.join(ENV_NAMES)}")
        for m in exp.methods:
            if m not in METHODS:
                raise ConfigError(f"methods: unknown method {m!r}; valid: {', '.join(METHODS)}")
        presets = stages.load(STAGE_SECTIONS[0]).presets  # every stage has the same names
        if exp.preset not in presets:
            raise ConfigError(f"preset: unknown preset {exp.preset!r}; valid: {', '.join(presets)}")
        for stage, section in exp.overrides.items():
            for key, value in section.items():
                if isinstance(value, dict) and (key not in exp.methods or stage not in PER_METHOD):
                    raise ConfigError(
                        f"[{stage}.{key}]: a per-method table belongs in "
                        f"{', '.join(f'[{s}.<method>]' for s in PER_METHOD)} and names one of "
                        f"this experiment's methods: {', '.join(exp.methods)}"
                    )
        for key, splits in (("eval_shapes", exp.eval_shapes), ("curve_shapes", exp.curve_shapes)):
            for split in splits:
                if split not in SHAPE_SPLITS or splits.count(split) > 1:
                    raise ConfigError(
                        f"{key}: {split!r} is unknown or repeated; valid: each of "
                        f"{', '.join(SHAPE_SPLITS)} at most once"
                    )
        if (exp.eval_shapes or exp.curve_shapes) and "shapes" in exp.overrides.get("eval", {}):
            raise ConfigError(
                "give the eval splits once: eval_shapes / curve_shapes, or [eval] shapes"
            )
        if not exp.envs or not exp.methods:
            raise ConfigError("an experiment names at least one env and one method")
        return exp


def _table(name: str, raw: Mapping[str, Any]) -> dict[str, Any]:
    """A checked top-level table of TABLES."""
    keys = TABLES[name]
    unknown = set(raw) - set(keys)
    if unknown:
        raise ConfigError(f"[{name}]: unknown key {sorted(unknown)[0]!r}; valid: {', '.join(keys)}")
    return {k: typed(f"{name}.{k}", v, keys[k]) for k, v in raw.items()}
