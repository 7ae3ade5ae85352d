"""Generated options: every stage's Config field is a flag with its doc, parsed by its type."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest
import typer
from typer.testing import CliRunner

from nerfrl import stages
from nerfrl.cli import app
from nerfrl.flags import field_docs, with_config_flags


@dataclass(frozen=True)
class Demo:
    """A stand-in stage config."""

    steps: int = 3  # optimiser steps
    rate: float = 0.5  # a learning rate
    kept: tuple[int, ...] = (1, 2)  # kept epochs
    fast: bool = False  # go fast
    device: str = "cpu"  # where


# fields a command takes from elsewhere: collect's env is its argument, ppo's env, views, res and
# single shape come from its encoder (or --env / --single-shape for state runs)
FROM_ELSEWHERE = {"collect": {"env"}, "ppo": {"views", "res"}}


@pytest.mark.parametrize("name", list(stages.STAGES))
def test_every_field_of_every_stage_is_a_documented_flag(name: str) -> None:
    config = stages.load(name).config
    text = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": "200"}).output
    docs = field_docs(config)
    assert "--preset" in text
    for f in dataclasses.fields(config):
        assert f.name in docs, f"{name}: {f.name} has no doc"
        if f.name not in FROM_ELSEWHERE.get(name, set()):
            assert f"--{f.name.replace('_', '-')}" in text, f"{name}: {f.name}"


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


@dataclass(frozen=True)
class Continued:
    """A field whose comment runs on below it."""

    mode: str = "a"  # a (the first) | b (the second) | c
    # (the third) | d
    after: int = 0  # its own doc

    # a comment after a blank line belongs to no field
    last: int = 1  # the last


def test_a_fields_comment_lines_below_it_continue_its_doc() -> None:
    docs = field_docs(Continued)
    assert docs["mode"] == "a (the first) | b (the second) | c (the third) | d"
    assert docs["after"] == "its own doc" and docs["last"] == "the last"
    text = CliRunner().invoke(app, ["pretrain", "--help"], env={"COLUMNS": "400"}).output
    balance = next(line for line in text.splitlines() if "--balance" in line)
    assert "equal share" in balance  # words on the comment's second line
