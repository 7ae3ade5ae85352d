"""Experiments as files: plan expansion, sharing, dry runs, resume, executors, the demo."""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest

from nerfrl.cli import main
from nerfrl.experiment import Experiment, Job, expand, load_plan
from nerfrl.names import METHODS
from nerfrl.stages import ConfigError
from nerfrl.store import Store

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted((ROOT / "experiments").glob("*.toml"))

# State-only runs: no dataset, no encoder, a few seconds each.
STATE_ONLY = {
    "name": "tiny-state",
    "envs": ["push"],
    "methods": ["keypoints", "random"],
    "seeds": [0],
    "ppo": {
        "steps": 128,
        "eval_every": 64,
        "eval_episodes": 2,
        "n_steps": 64,
        "batch_size": 32,
        "n_envs": 1,
    },
}


def cli(store: Path, *args: str) -> tuple[int, str, str]:
    o, e = io.StringIO(), io.StringIO()
    with redirect_stdout(o), redirect_stderr(e):
        code = main(["--store", str(store), *args])
    return code, o.getvalue(), e.getvalue()


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_every_shipped_experiment_expands(path: Path) -> None:
    exp = Experiment.load(path)
    plan = expand(exp)
    ids = [n.id for n in plan.nodes]
    assert len(ids) == len(set(ids))
    assert set(plan.compares) == set(exp.envs)
    # parents always come before their children
    seen: set[str] = set()
    for n in plan.nodes:
        assert all(p.id in seen for p in n.inputs.values()), n.label
        seen.add(n.id)


def test_plan_shares_dataset_and_encoders_and_ids_are_stable() -> None:
    exp = Experiment.load(ROOT / "experiments" / "paper-mug.toml")
    plan = expand(exp)
    by_stage: dict[str, list] = {}
    for n in plan.nodes:
        by_stage.setdefault(n.stage, []).append(n)
    learned = [m for m in exp.methods if METHODS[m].state is None]
    states = [m for m in exp.methods if METHODS[m].state not in (None, "random")]
    # one dataset per environment for all methods, but Multi-CURL's perturbed views
    assert "multi-curl" in learned
    perturbed = [n for n in by_stage["collect"] if n.cfg.perturbed_views]
    assert len(by_stage["collect"]) == 2 and len(perturbed) == 1
    for n in by_stage["pretrain"]:
        assert n.inputs["data"].cfg.perturbed_views == (n.method == "multi-curl")
    assert len(by_stage["pretrain"]) == len(learned)  # one encoder per method ...
    assert len(by_stage["freeze"]) == len(learned)
    ppo = by_stage["ppo"]  # ... for all seeds; random actions learn nothing: one run
    assert len(ppo) == (len(learned) + len(states)) * len(exp.seeds) + ("random" in exp.methods)
    frozen = {n.inputs["encoder"].id for n in ppo if "encoder" in n.inputs}
    assert frozen == {n.id for n in by_stage["freeze"]}
    assert all(n.env == "mug" and n.seed in exp.seeds for n in ppo)
    again = expand(Experiment.load(ROOT / "experiments" / "paper-mug.toml"))
    assert [n.id for n in again.nodes] == [n.id for n in plan.nodes]


def test_untrained_and_probe_data_follow_the_study_scripts() -> None:
    """The door study's nodes are what its commands were: the untrained encoder is comp.+image
    pretrained for 0 epochs, and every freeze scores its probes on the [probe_data] dataset."""
    plan = expand(Experiment.load(ROOT / "experiments" / "cpu-door.toml"))
    pre = {n.method: n for n in plan.nodes if n.stage == "pretrain"}
    assert pre["untrained"].cfg.epochs == 0 and pre["comp+image"].cfg.epochs > 0
    assert (pre["untrained"].cfg.encoder, pre["untrained"].cfg.decoder) == ("image", "comp-nerf")
    assert pre["untrained"].cfg.cnn_width == pre["comp+image"].cfg.cnn_width == 8
    probes = {n.inputs["probe"].id for n in plan.nodes if n.stage == "freeze"}
    (probe,) = [n for n in plan.nodes if n.id in probes]
    assert (probe.cfg.n, probe.cfg.seed) == (1000, 1)


def test_pretrain_nodes_get_the_presets_per_env_entries() -> None:
    """An experiment's encoder is the one `nerfrl pretrain --preset cpu` builds on that env's
    data (door: the posed tri-plane), not the preset's base entry."""
    from nerfrl import stages

    exp = Experiment.from_dict(
        {
            "name": "envs",
            "preset": "cpu",
            "envs": ["door", "push"],
            "methods": ["comp+image"],
            "seeds": [0],
        }
    )
    pre = {n.label.split()[0]: n.cfg for n in expand(exp).nodes if n.stage == "pretrain"}
    want = stages.load("pretrain").make_config(
        "cpu", env="door", encoder="image", decoder="comp-nerf"
    )
    assert pre["door"] == want and pre["door"].pose and pre["door"].field == "triplane"
    assert not pre["push"].pose and pre["push"].epochs == 4


def test_changing_one_budget_changes_only_downstream_ids() -> None:
    raw = tomllib.loads((ROOT / "experiments" / "demo.toml").read_text())
    a = {n.label: n.id for n in expand(Experiment.from_dict(raw)).nodes}
    raw["ppo"] = {**raw.get("ppo", {}), "steps": 999}
    b = {n.label: n.id for n in expand(Experiment.from_dict(raw)).nodes}
    assert a.keys() == b.keys()
    changed = {k for k in a if a[k] != b[k]}
    # the dataset and encoder stay; every ppo run and the compare change
    assert changed == {
        "door compare",
        "door comp+image @best seed 0",
        "door keypoints seed 0",
        "door random seed 0",
    }


def test_a_method_table_overrides_only_that_methods_nodes() -> None:
    raw = {
        "envs": ["door"],
        "methods": ["comp+image", "keypoints", "random"],
        "ppo": {"steps": 2000, "keypoints": {"steps": 9000}},
    }
    steps = {
        n.label: n.cfg.steps for n in expand(Experiment.from_dict(raw)).nodes if n.stage == "ppo"
    }
    assert steps == {
        "door comp+image @best seed 0": 2000,
        "door keypoints seed 0": 9000,
        "door random seed 0": 2000,
    }
    for bad in ({"ppo": {"conv-c": {"steps": 1}}}, {"collect": {"keypoints": {"n": 8}}}):
        with pytest.raises(ConfigError, match=r"per-method table .* comp\+image, keypoints"):
            Experiment.from_dict({"envs": ["door"], "methods": ["comp+image", "keypoints"], **bad})


def test_a_render_table_adds_surfaces_for_every_nerf_checkpoint() -> None:
    raw = {
        "envs": ["mug"],
        "methods": ["comp+image", "conv-c"],
        "checkpoints": ["10", "best"],
        "render": {"mesh": True, "geometry": 8},
    }
    renders = [n for n in expand(Experiment.from_dict(raw)).nodes if n.stage == "render"]
    assert sorted((n.label, n.cfg.checkpoint) for n in renders) == [
        ("mug comp+image @10 render", "10"),
        ("mug comp+image @best render", "best"),
    ]
    assert all(n.cfg.mesh and n.cfg.geometry == 8 for n in renders)
    del raw["render"]
    assert not any(n.stage == "render" for n in expand(Experiment.from_dict(raw)).nodes)


def test_bad_experiment_files_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown method 'nerf'; valid: comp\\+field"):
        Experiment.from_dict({"envs": ["push"], "methods": ["nerf"]})
    with pytest.raises(ConfigError, match="unknown env 'kitchen'; valid: mug, push, door"):
        Experiment.from_dict({"envs": ["kitchen"], "methods": ["keypoints"]})
    with pytest.raises(ConfigError, match="unknown key"):
        Experiment.from_dict({"envs": ["push"], "methods": ["keypoints"], "sedes": [1]})
    bad = tmp_path / "bad.toml"
    bad.write_text("envs = [push")
    (tmp_path / "store").mkdir()
    code, _, err = cli(tmp_path / "store", "run", str(bad))
    assert code == 2 and "not valid TOML" in err


def _write(tmp_path: Path, raw: dict) -> Path:
    def value(v: object) -> str:
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return str(v)

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines += [f"[{k}]", *(f"{kk} = {value(vv)}" for kk, vv in v.items())]
    path = tmp_path / f"{raw['name']}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_dry_run_runs_nothing(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    code, _, err = cli(store, "run", str(_write(tmp_path, STATE_ONLY)), "--dry-run")
    assert code == 0 and "to run" in err and "expected" not in err
    assert Store(store).artifacts() == []
    code, _, err = cli(store, "run", str(_write(tmp_path, STATE_ONLY)), "--dry-run", "--estimate")
    assert code == 0 and "expected: about" in err  # what it would cost, still running nothing
    assert Store(store).artifacts() == [] and Store(store).leftovers() == []


@pytest.mark.slow
def test_resume_after_kill_reuses_finished_and_recomputes_half_done(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    path = _write(tmp_path, {**STATE_ONLY, "seeds": [0, 1]})
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfrl", "--store", str(store), "run", str(path), "--no-estimate"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not Store(store).artifacts("ppo"):
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {a.id for a in Store(store).artifacts()}
    assert first, "nothing finished before the kill"
    code, _, err = cli(store, "run", str(path), "--no-estimate")
    assert code == 0, err
    plan = expand(Experiment.load(path))
    final = {a.id for a in Store(store).artifacts()}
    assert {n.id for n in plan.nodes} <= final and first <= final
    assert cli(store, "gc")[0] == 0  # clears the killed run's half-done work
    assert Store(store).leftovers() == []


@pytest.mark.slow
def test_local_jobs_and_ray_executors_give_identical_artifacts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("ray")
    # Ray's workers run at nice 15; beside the other test process they would get almost no CPU
    monkeypatch.setenv("RAY_worker_niceness", "0")
    path = _write(tmp_path, STATE_ONLY)
    ids = {}
    for name, args in {"serial": [], "jobs": ["--jobs", "2"], "ray": ["--executor", "ray"]}.items():
        store = tmp_path / name
        store.mkdir()
        code, _, err = cli(store, "run", str(path), "--no-estimate", *args)
        assert code == 0, err
        ids[name] = sorted((a.stage, a.id) for a in Store(store).artifacts())
        curves = sorted(Store(store).root.glob("ppo/*/curve.json"))
        ids[name + "-curves"] = [c.read_bytes() for c in curves]
    assert ids["serial"] == ids["jobs"] == ids["ray"]
    assert ids["serial-curves"] == ids["jobs-curves"] == ids["ray-curves"]
    import ray

    ray.shutdown()


# (file text after `envs` / `methods`, the text the error line must hold besides the file name)
BAD_FILES = [
    ('seeds = ["zero"]', "seeds = ['zero'] is not a list of integers"),
    ("seeds = 1", "seeds = 1 is not a list of integers"),
    ("name = 3", "name = 3 is not a string"),
    ("sedes = [1]", "unknown key 'sedes'; valid:"),
    ('preset = "huge"', "unknown preset 'huge'; valid: tiny, cpu, paper"),
    ("pretrain = 3", "pretrain = 3 is not a table"),
    ('[ppo]\nsteps = "many"', "ppo: steps = 'many' (from file [ppo]) is not an integer"),
    ("[ppo]\nstepz = 1", "ppo has no parameter 'stepz' (set by file [ppo]); valid:"),
    ("[ppo]\nnormalize = 1", "ppo: normalize = 1 (from file [ppo]) is not true or false"),
    ("[ppo.keypoints]\nsteps = 1.5", "steps = 1.5 (from file [ppo.keypoints]) is not an integer"),
    ('[ppo]\nres = [64, "x"]', "ppo: res = [64, 'x'] (from file [ppo]) is not an integer or"),
]


@pytest.mark.parametrize(("text", "message"), BAD_FILES, ids=[t for t, _ in BAD_FILES])
def test_every_malformed_experiment_value_is_one_line_exit_2(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'envs = ["door"]\nmethods = ["keypoints"]\n{text}\n')
    (tmp_path / "store").mkdir()
    code, _, err = cli(tmp_path / "store", "run", str(path), "--dry-run")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"error: experiment file {path}: ") and message in lines[0], err


def test_dry_run_shows_each_nodes_config_and_where_each_value_came_from(tmp_path: Path) -> None:
    from nerfrl import stages

    path = tmp_path / "e.toml"
    path.write_text(
        'envs = ["door"]\nmethods = ["comp+image"]\npreset = "cpu"\n'
        '[pretrain]\nlr = 0.002\n[ppo."comp+image"]\nsteps = 4096\n'
    )
    (tmp_path / "store").mkdir()
    code, out, err = cli(tmp_path / "store", "run", str(path), "--dry-run")
    assert code == 0, err
    text = " ".join(out.split())
    pretrain = text[text.index("pretrain ") : text.index("freeze ")]
    assert "lr = 0.002 # file [pretrain]" in pretrain
    steps = stages.load("pretrain").make_config("cpu", env="door").steps
    assert f"steps = {steps} # preset cpu:door" in pretrain
    ppo = text[text.index(" ppo ") :]
    assert "steps = 4096 # file [ppo.comp+image]" in ppo
    assert "views = 4 # encoder's data" in ppo


def test_eval_shapes_adds_a_best_checkpoint_eval_per_run_and_split() -> None:
    plan = expand(Experiment.load(ROOT / "experiments" / "unseen-shapes.toml"))
    runs = [n for n in plan.nodes if n.stage == "ppo"]
    evals = [n for n in plan.nodes if n.stage == "eval" and not n.curve]
    curves = [n for n in plan.nodes if n.stage == "eval" and n.curve]
    assert all(r.cfg.shapes == "train" for r in runs)
    assert len(evals) == 2 * len(runs)
    assert {(e.inputs["policy"].id, e.cfg.shapes) for e in evals} == {
        (r.id, s) for r in runs for s in ("train", "test")
    }
    assert all(e.cfg.mask_perturb == "none" and e.cfg.checkpoint == "best" for e in evals)
    assert all(e.cfg.shapes == "test" and e.cfg.video == 0 for e in curves)
    assert {(e.inputs["policy"].id, e.cfg.checkpoint) for e in curves} == {
        (r.id, c) for r in runs for c in (*(str(15360 * k) for k in range(1, 8)), "last")
    }
    probes = {n.inputs["probe"].id for n in plan.nodes if n.stage == "freeze"}
    assert {n.cfg.shapes for n in plan.nodes if n.id in probes} == {"test"}


@pytest.mark.parametrize("key", ["eval_shapes", "curve_shapes"])
def test_eval_shapes_is_checked(key: str) -> None:
    base = {"envs": ["door"], "methods": ["keypoints"], "preset": "tiny"}
    with pytest.raises(ConfigError, match=f"{key}: 'train' is unknown or repeated"):
        Experiment.from_dict({**base, key: ["train", "train"]})
    with pytest.raises(ConfigError, match="single-shape"):
        expand(Experiment.from_dict({**base, "methods": ["pose"], key: ["test"]}))


def test_curve_evaluations_leave_every_other_id_alone() -> None:
    """curve_shapes adds eval nodes only; the other nodes keep their ids."""
    base = {"envs": ["door"], "methods": ["comp+image", "keypoints"], "preset": "tiny"}
    plain = {n.id for n in expand(Experiment.from_dict(base)).nodes if n.stage != "compare"}
    more = expand(Experiment.from_dict({**base, "curve_shapes": ["test"]})).nodes
    assert plain == {n.id for n in more if not n.curve and n.stage != "compare"}


@pytest.mark.parametrize(
    ("every", "steps", "n_envs", "want"),
    [
        (1024, 2048, 2, ["1024", "last"]),
        (1001, 3000, 8, ["1008", "2008", "last"]),  # the first step at or past, in steps of 8
        (4096, 2048, 2, ["last"]),
    ],
)
def test_checkpoint_steps_are_the_ones_ppo_saves(
    every: int, steps: int, n_envs: int, want: list[str]
) -> None:
    from nerfrl.experiment.plan import checkpoint_steps
    from nerfrl.stages.ppo import Config

    cfg = Config(env="door", state="keypoints", steps=steps, checkpoint_every=every, n_envs=n_envs)
    assert checkpoint_steps(cfg) == want


def test_a_render_report_covers_every_decoder_that_draws_and_the_probe_data() -> None:
    raw = {
        "envs": ["door"],
        "methods": ["comp+image", "conv-c", "curl"],
        "probe_data": {"n": 10, "shapes": "test"},
        "render": {"report": 8, "geometry": 2},
    }
    renders = {n.label: n for n in expand(Experiment.from_dict(raw)).nodes if n.stage == "render"}
    assert sorted(renders) == [
        "door comp+image @best render",
        "door comp+image @best render probe data",
        "door conv-c @best render",
        "door conv-c @best render probe data",
    ]
    assert renders["door conv-c @best render"].cfg.geometry == 0  # no field: no geometry
    assert not renders["door conv-c @best render"].cfg.orbit
    probe = renders["door comp+image @best render probe data"].inputs["data"]
    assert probe.cfg.shapes == "test"


def test_a_job_keeps_its_results_and_says_how_far_along_it_is() -> None:
    plan = expand(Experiment.from_dict(STATE_ONLY))
    job = Job(plan.nodes[0])
    job.started -= 120  # two minutes in
    for line in ["ppo: step 0/128, 0.0 min: success 0.00, return 0.00", "ppo: 32/128 (25%), 3 s"]:
        job.see(line)
    assert job.results == ["ppo: step 0/128, 0.0 min: success 0.00, return 0.00"]
    assert job.last == "ppo: 32/128 (25%), 3 s"
    assert job.status().startswith("2.0 min, 25%, ~6 min left")


def test_state_runs_are_single_shape_where_the_file_says_and_pose_always() -> None:
    def shapes(name: str) -> dict[str, set[bool]]:
        plan = expand(Experiment.load(ROOT / "experiments" / f"{name}.toml"))
        out: dict[str, set[bool]] = {}
        for n in plan.nodes:
            if n.stage == "ppo" and n.cfg.state is not None:
                out.setdefault(n.method, set()).add(n.cfg.single_shape)
        return out

    assert shapes("mug-budget") == {"keypoints": {False}, "pose": {True}}
    assert shapes("cpu-push") == {"keypoints": {True}, "pose": {True}, "random": {False}}
    assert shapes("paper-single-shape") == {"keypoints": {True}, "pose": {True}}


def test_the_runner_takes_the_deepest_ready_node_first(tmp_path: Path) -> None:
    """A finished run's evaluations come before the next run; parents always first; a node
    another process is building goes last."""
    from nerfrl.experiment.execute import ready_in_order

    raw = {"envs": ["door"], "methods": ["comp+image", "keypoints"], "seeds": [0, 1]}
    plan = expand(Experiment.from_dict({**raw, "preset": "tiny", "eval_shapes": ["test"]}))
    store = Store(tmp_path)
    rest, order = list(plan.nodes), []
    while rest:
        order.append(ready_in_order(rest, store)[0])
        rest.remove(order[-1])
    seen: set[str] = set()
    for n in order:
        assert all(p.id in seen for p in n.inputs.values())
        seen.add(n.id)
    stages_ = [n.stage for n in order]
    first_eval = stages_.index("eval")
    assert first_eval < len(stages_) - 1 - stages_[::-1].index("ppo")  # before the last run
    assert order[first_eval].inputs["policy"] is order[first_eval - 1]  # right after its run
    states = [n for n in plan.nodes if n.stage == "ppo" and n.method == "keypoints"]
    assert ready_in_order(states, store)[0] is states[0]
    with store.lock(states[0].id):  # as another process's build holds it
        assert store.building(states[0].id)
        assert ready_in_order(states, store) == [states[1], states[0]]
    assert not store.building(states[0].id)


def test_only_keeps_the_named_rows_with_a_compare_of_their_own(tmp_path: Path) -> None:
    path = _write(tmp_path, {**STATE_ONLY, "methods": ["keypoints", "random"]})
    full, part = load_plan(path), load_plan(path, "keypoints")
    assert {n.method for n in part.nodes if n.stage == "ppo"} == {"keypoints"}
    assert {n.id for n in part.nodes if n.stage == "ppo"} < {n.id for n in full.nodes}
    assert part.compares["push"].id != full.compares["push"].id
    with pytest.raises(
        ConfigError, match=r"--only 'pose': pose is not a method .* keypoints, random"
    ):
        load_plan(path, "pose")


def test_publishing_part_way_keeps_the_runs_built_so_far(tmp_path: Path) -> None:
    """Before its compare is built, a study's curve file holds the runs the store has, added
    to the ones an earlier store wrote there."""
    from nerfrl.experiment import run_node
    from nerfrl.experiment.execute import _payload
    from nerfrl.stages.compare import read_runs

    store = tmp_path / "store"
    store.mkdir()
    raw = {**STATE_ONLY, "methods": ["keypoints"], "seeds": [0, 1]}
    path = _write(tmp_path, {**raw, "publish": {"out": str(tmp_path / "out")}})
    plan = load_plan(path)
    first, second = [n for n in plan.nodes if n.stage == "ppo"]
    run_node(*_payload(first, Store(store)))
    assert cli(store, "publish", str(path))[0] == 0
    curve = tmp_path / "out" / "runs" / f"{plan.compares['push'].id[:12]}.csv"
    assert {r.seed for r in read_runs(curve)} == {0}
    for a in Store(store).artifacts("ppo"):  # a new machine: the first run's store is gone
        shutil.rmtree(a.path)
    run_node(*_payload(second, Store(store)))
    assert cli(store, "publish", str(path))[0] == 0
    assert {r.seed for r in read_runs(curve)} == {0, 1}


def test_a_node_built_by_another_run_meanwhile_is_taken_as_reused(tmp_path: Path) -> None:
    from nerfrl.experiment import execute, run_node
    from nerfrl.experiment.execute import _payload

    store = Store(tmp_path / "store")
    (tmp_path / "store").mkdir()
    plan = load_plan(_write(tmp_path, {**STATE_ONLY, "methods": ["keypoints"], "seeds": [0, 1]}))
    other = [n for n in plan.nodes if n.stage == "ppo"][1]
    done: list[tuple[str, bool]] = []

    def on_done(n, reused: bool) -> None:  # noqa: ANN001
        done.append((n.id, reused))
        if len(done) == 1:  # the other run finishes seed 1 while this one runs seed 0
            run_node(*_payload(other, store))

    execute(plan, store, on_done=on_done)
    assert (other.id, True) in done and (other.id, False) not in done
    assert all(store.find(n.stage, n.id) for n in plan.nodes)


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failed_job_skips_what_needs_it_and_the_rest_runs_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, jobs: int
) -> None:
    """A study of many hours must not stop at one failed run: its dependents are skipped, the
    other rows finish, and the run ends with an error naming the failure."""
    import importlib

    ex = importlib.import_module("nerfrl.experiment.execute")  # the module, not its function
    store = Store(tmp_path / "store")
    (tmp_path / "store").mkdir()
    plan = load_plan(_write(tmp_path, STATE_ONLY))
    bad = next(n for n in plan.nodes if n.method == "keypoints")
    real_sub, real_node = ex._run_subprocess, ex.run_node

    def run(job: Job, *payload: object) -> str:  # jobs in processes
        if job.node.id == bad.id:
            raise RuntimeError(f"ppo {bad.label} failed: boom")
        return real_sub(job, *payload)

    def run_node(store_root: str, stage: str, params: dict, *rest: object) -> str:  # in-process
        if stage == "ppo" and params.get("state") == "keypoints":
            raise RuntimeError("boom")
        return real_node(store_root, stage, params, *rest)

    monkeypatch.setattr(ex, "_run_subprocess", run)
    monkeypatch.setattr(ex, "run_node", run_node)
    failed: list[str] = []
    done: list[str] = []
    with pytest.raises(RuntimeError, match="boom"):
        ex.execute(
            plan,
            store,
            jobs=jobs,
            on_done=lambda n, _: done.append(n.stage + " " + n.method),
            on_failed=lambda n, why: failed.append(n.id),
        )
    assert failed == [bad.id] and done == ["ppo random"]  # compare needs keypoints: skipped
    assert store.find("compare", next(n for n in plan.nodes if n.stage == "compare").id) is None
