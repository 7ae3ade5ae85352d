"""Generated options: every pretrain Config field is a flag with its doc, parsed by its type."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import typer
from typer.testing import CliRunner

from nerfrl.cli import app
from nerfrl.flags import field_docs, with_config_flags
from nerfrl.stages.pretrain import Config


@dataclass(frozen=True)
class Demo:
    """A stand-in stage config."""

    steps: int = 3  # optimiser steps
    rate: float = 0.5  # a learning rate
    kept: tuple[int, ...] = (1, 2)  # kept epochs
    fast: bool = False  # go fast
    device: str = "cpu"  # where


def test_every_pretrain_field_is_a_documented_flag() -> None:
    text = CliRunner().invoke(app, ["pretrain", "--help"], env={"COLUMNS": "200"}).output
    docs = field_docs(Config)
    for f in dataclasses.fields(Config):
        assert f"--{f.name.replace('_', '-')}" in text, f.name
        assert f.name in docs, f"{f.name} has no doc comment"


def test_generated_flags_parse_types_and_pass_only_what_was_given() -> None:
    seen: list[dict] = []
    demo = typer.Typer()

    @demo.command()
    @with_config_flags(Demo, skip=("device",))
    def cmd(name: str = "x", **overrides: object) -> None:
        seen.append({"name": name, **overrides})

    runner = CliRunner()
    result = runner.invoke(demo, ["--steps", "7", "--kept", "4", "--kept", "5", "--fast"])
    assert result.exit_code == 0, result.output
    assert seen[-1] == {"name": "x", "steps": 7, "rate": None, "kept": (4, 5), "fast": True}
    assert runner.invoke(demo, ["--device", "cuda"]).exit_code == 2  # skipped: not a flag
    bad = runner.invoke(demo, ["--steps", "many"])
    assert bad.exit_code == 2 and "steps" in bad.output
