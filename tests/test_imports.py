"""The package's import arrows point one way: cli -> (page | board) -> experiment -> stages ->
(envs | models | rl | plots) -> store, with the small shared modules (errors, names, progress,
flags) open to all and no stage importing another stage. Imports inside functions count too."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "nerfrl"
LAYER = {
    "__main__": -1,
    "cli": 0,
    "page": 0.5,  # what the CLI shows of a plan and of runs: below it, above what they show
    "board": 0.5,
    "experiment": 1,
    "stages": 2,
    "envs": 3,
    "models": 3,
    "rl": 3,
    "plots": 3,
    "store": 4,
}
SHARED = {"errors", "names", "progress", "flags", "__init__"}


def room(module: str) -> str:
    """nerfrl.models.decoders.nerf -> models; nerfrl.cli -> cli."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imports() -> list[tuple[str, str]]:
    """(importing module, imported nerfrl module) for every import in the package."""
    found = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC.parent).with_suffix("")
        me = ".".join(rel.parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [f"{node.module}.{a.name}" for a in node.names]
                targets = [node.module] + [
                    n
                    for n in names
                    if (SRC.parent / n.replace(".", "/")).with_suffix(".py").is_file()
                ]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            found += [(me, t) for t in targets if t.startswith("nerfrl.") or t == "nerfrl"]
    return found


def test_the_walk_sees_the_package() -> None:
    pairs = imports()
    assert ("nerfrl.cli", "nerfrl.stages") in pairs
    assert any(a.startswith("nerfrl.stages.") and b.startswith("nerfrl.models") for a, b in pairs)


def allowed(me: str, target: str) -> bool:
    a, b = room(me), room(target)
    if a == b == "stages":  # the registry names stages; a stage imports no other stage
        return target == "nerfrl.stages" or me == "nerfrl.stages" or target == me
    if b in SHARED or a == b:
        return True
    if a in SHARED:  # shared modules stay leaves
        return False
    return LAYER[b] > LAYER[a] or LAYER[a] == LAYER[b] == 3  # envs, models, rl, plots: siblings


def test_arrows_point_down_and_no_stage_imports_another() -> None:
    assert [f"{me} -> {t}" for me, t in imports() if not allowed(me, t)] == []


def test_the_rule_catches_what_it_should() -> None:
    assert not allowed("nerfrl.stages.eval", "nerfrl.stages.ppo")
    assert not allowed("nerfrl.models.train", "nerfrl.stages")
    assert not allowed("nerfrl.store", "nerfrl.models")
    assert not allowed("nerfrl.errors", "nerfrl.store")
    assert allowed("nerfrl.cli", "nerfrl.stages") and allowed("nerfrl.rl.policy", "nerfrl.models")
