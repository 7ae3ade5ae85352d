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


@pytest.mark.parametrize("name", list(stages.STAGES))
def test_a_stages_summary_and_inputs_name_what_exists(name: str) -> None:
    """`nerfrl ls` shows SUMMARY's parameters of every artifact, and INPUTS' stages build the
    inputs: names that are no field or stage would break them."""
    stage = stages.load(name)
    assert set(stage.summary) <= stage.field_names, name
    assert set(stage.inputs.values()) <= set(stages.STAGES), name
