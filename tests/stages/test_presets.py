"""Presets are data: validated overrides of each stage's Config, never restating a default, and
every stage has the same three (`--preset` means the same on every command)."""

from __future__ import annotations

import dataclasses

import pytest

from nerfrl import stages
from nerfrl.names import ENV_NAMES


@pytest.mark.parametrize("name", list(stages.STAGES))
def test_presets_override_fields_with_valid_values_only(name: str) -> None:
    stage = stages.load(name)
    assert set(stage.presets) == {"tiny", "cpu", "paper"}
    defaults = {f.name: f.default for f in dataclasses.fields(stage.config)}

    def flat(entry: dict, where: str) -> dict[str, tuple[str, object]]:
        out = {}
        for key, value in entry.items():
            if isinstance(value, dict):  # a per-env block, or one per value of a preset key
                field, _, choice = key.partition("=")
                assert key in ENV_NAMES or (field in stage.preset_keys and choice), (where, key)
                out |= flat(value, f"{where}.{key}")
            else:
                out[f"{where}.{key}"] = (key, value)
        return out

    for preset, entry in stage.presets.items():
        for where, (field, value) in flat(entry, preset).items():
            assert field in defaults, (preset, where)
            assert value != defaults[field], f"{name} {preset}: {where} restates the default"
        for env in ENV_NAMES:  # builds, so every value passes the Config's range checks
            stage.make_config(preset, env=env)
            for block in blocks(entry, env):  # and each "decoder=curl" block on top
                field, _, choice = block.partition("=")
                resolved = stage.resolve(preset, env, [("flag", {field: choice})])
                assert getattr(resolved.cfg, field) == choice, (preset, env, block)


def blocks(entry: dict, env: str) -> set[str]:
    """The per-value blocks ("decoder=curl") a preset entry holds for `env`, at either level."""
    scopes = [entry, entry.get(env) if isinstance(entry.get(env), dict) else {}]
    return {k for scope in scopes for k, v in scope.items() if "=" in k and isinstance(v, dict)}


@pytest.mark.parametrize("name", list(stages.STAGES))
def test_a_stages_summary_and_inputs_name_what_exists(name: str) -> None:
    """`nerfrl ls` shows SUMMARY's parameters of every artifact, and INPUTS' stages build the
    inputs: names that are no field or stage would break them."""
    stage = stages.load(name)
    assert set(stage.summary) <= stage.field_names, name
    assert set(stage.inputs.values()) <= set(stages.STAGES), name


def budget(preset: str, env: str) -> dict[str, int]:
    """What a preset costs on `env`: the samples it collects, the optimiser steps pretrain can
    take on them at most (every epoch over the whole dataset, cut at `steps`), the PPO
    environment steps and the evaluation rollouts."""
    n = stages.load("collect").make_config(preset, env=env).n
    pre = stages.load("pretrain").make_config(preset, env=env)
    per_epoch = -(-n // pre.batch)
    steps = min(pre.epochs * per_epoch, pre.steps) if pre.steps > 0 else pre.epochs * per_epoch
    ppo = stages.load("ppo").make_config(preset, env=env)
    ev = stages.load("eval").make_config(preset, env=env)
    return {
        "samples": n,
        "pretrain steps": steps,
        "ppo steps": ppo.steps,
        "eval episodes": ev.episodes,
        "ppo eval episodes": ppo.eval_episodes,
    }


@pytest.mark.parametrize("env", ENV_NAMES)
def test_tiny_costs_less_than_cpu_and_cpu_no_more_than_paper(env: str) -> None:
    """`tiny` is the smoke run and `paper` the GPU scale: every budget of a stage grows from
    tiny to cpu and does not shrink from cpu to paper."""
    tiny, cpu, paper = (budget(p, env) for p in ("tiny", "cpu", "paper"))
    for key in tiny:
        assert tiny[key] < cpu[key] <= paper[key], (env, key, tiny[key], cpu[key], paper[key])


@pytest.mark.parametrize("preset", ["tiny", "cpu", "paper"])
def test_a_ppo_preset_evaluates_and_checkpoints_within_its_budget(preset: str) -> None:
    """A preset's run draws a learning curve (evaluation points after the start) and keeps a
    checkpoint before its end, in whole rollouts of all its envs."""
    cfg = stages.load("ppo").make_config(preset, env="door")
    rollout = cfg.n_steps * cfg.n_envs
    trained = -(-cfg.steps // rollout) * rollout  # SB3 ends on a whole rollout
    assert trained // cfg.eval_every >= 2, (preset, cfg.steps, cfg.eval_every)
    assert cfg.checkpoint_every <= cfg.steps, preset
    assert cfg.batch_size <= rollout, preset


@pytest.mark.parametrize("env", ENV_NAMES)
def test_the_cpu_preset_budgets_pretrain_in_steps_and_gives_curl_more(env: str) -> None:
    """`cpu` pretrain runs are step budgets (the same run on any machine), and where a CURL
    block exists it gives CURL more steps than the NeRF (a CURL step costs a fraction of a
    NeRF step: the same core-minutes); a flag still overrides the block."""
    stage = stages.load("pretrain")
    nerf = stage.make_config("cpu", env=env)
    curl = stage.make_config("cpu", env=env, decoder="curl")
    assert nerf.steps > 0 and curl.steps > 0
    has_block = "decoder=curl" in blocks(stage.presets["cpu"], env)
    assert (curl.steps > nerf.steps) == has_block, (env, nerf.steps, curl.steps)
    assert stage.make_config("cpu", env=env, decoder="curl", steps=100).steps == 100
    if has_block:
        resolved = stage.resolve("cpu", env, [("file", {"decoder": "curl"}), ("flag", {})])
        assert resolved.sources["steps"] == f"preset cpu:{env}:decoder=curl"
