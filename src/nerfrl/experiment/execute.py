"""Running a plan: every node the store lacks, parents before children, in worker processes
(each pinned to a core of its own with `pin`), or as Ray tasks."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Collection
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nerfrl import stages
from nerfrl.errors import UserError
from nerfrl.experiment.plan import Node, Plan
from nerfrl.stages import ConfigError, split_params
from nerfrl.store import Store

STATUS_SECONDS = 20.0
"""How often the running jobs' last lines are reported (a log never goes a minute without)."""


def run_node(
    store_root: str,
    stage: str,
    params: dict[str, Any],
    runtime: dict[str, Any],
    input_ids: dict[str, str],
) -> str:
    """Build one node from plain data (so a worker process or a Ray task can run it)."""
    store = Store(Path(store_root))
    s = stages.load(stage)
    cfg = s.config(**params, **runtime)
    inputs = {slot: store.get(id) for slot, id in input_ids.items()}
    return s.run(store, cfg, inputs).artifact.id


def _payload(node: Node, store: Store) -> tuple[str, str, dict, dict, dict]:
    params, runtime = split_params(node.cfg)
    return str(store.root), node.stage, params, runtime, {s: n.id for s, n in node.inputs.items()}


RESULT = re.compile(r"^(ppo: step \d+|report: step \d+)")
"""Lines a stage prints as results (an evaluation's success, a representation report)."""
DONE = re.compile(r"\((\d+)%\)")


@dataclass
class Job:
    """A node running in a worker process: when it started, the last line it printed, the
    result lines it printed so far, and the core it is pinned to (None: not pinned)."""

    node: Node
    core: int | None = None
    started: float = field(default_factory=time.monotonic)
    last: str = ""
    results: list[str] = field(default_factory=list)
    fraction: float = 0.0
    """How far along it is, from its last progress line's percentage."""

    @property
    def minutes(self) -> float:
        return (time.monotonic() - self.started) / 60

    def see(self, line: str) -> None:
        self.last = line
        if RESULT.match(line):
            self.results.append(line)
        if m := DONE.search(line):
            self.fraction = int(m.group(1)) / 100

    def status(self) -> str:
        """Its elapsed minutes, how far along it is and the time left at that pace."""
        if not 0 < self.fraction < 1:
            return f"{self.minutes:.1f} min"
        left = self.minutes * (1 - self.fraction) / self.fraction
        return f"{self.minutes:.1f} min, {self.fraction:.0%}, ~{left:.0f} min left"


def _run_subprocess(
    job: Job, store_root: str, stage: str, params: dict, runtime: dict, inputs: dict
) -> str:
    """One node in a fresh interpreter (stages may start pools of their own); its stderr lines
    (progress, reports) are kept in `job.last` for the plan's status lines. A pinned job and
    the processes it starts run on its core alone, with one torch thread."""
    payload = json.dumps([store_root, stage, params, runtime, inputs])
    env, preexec = None, None
    if job.core is not None:
        core = job.core
        env = {**os.environ, "OMP_NUM_THREADS": "1"}

        def preexec() -> None:
            os.sched_setaffinity(0, {core})

    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfrl.experiment", payload],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=preexec,
    )
    assert proc.stderr is not None and proc.stdout is not None
    for line in proc.stderr:
        if line.strip():
            job.see(line.strip())
    stdout = proc.stdout.read()
    if proc.wait() != 0:
        raise RuntimeError(f"{stage} {job.node.label} failed: {job.last or '(no output)'}")
    return stdout.strip().splitlines()[-1]


StatusFn = Callable[[list[Job]], None]
DoneFn = Callable[[Node, bool], None]
FailedFn = Callable[[Node, str], None]


def depends_on(node: Node, ids: Collection[str]) -> bool:
    """Whether `node` descends from any of the nodes `ids` names."""
    return any(i.id in ids or depends_on(i, ids) for i in node.inputs.values())


def cores_for(jobs: int) -> list[int]:
    """The cores `jobs` pinned jobs take: this process's first `jobs` allowed cores."""
    allowed = sorted(os.sched_getaffinity(0))
    if jobs > len(allowed):
        raise ConfigError(
            f"--pin with --jobs {jobs}: this process may use {len(allowed)} cores "
            f"({', '.join(map(str, allowed))}); valid: --jobs 1 to {len(allowed)}"
        )
    return allowed[:jobs]


def execute(
    plan: Plan,
    store: Store,
    jobs: int = 1,
    executor: str = "local",
    address: str | None = None,
    on_done: DoneFn | None = None,
    on_status: StatusFn | None = None,
    pin: bool = False,
    on_failed: FailedFn | None = None,
) -> None:
    """Run every node the store lacks, parents before children. With jobs > 1, `on_status`
    gets the running jobs every STATUS_SECONDS and whenever one starts or ends; with `pin`,
    each job runs on a core of its own (a benchmark's lanes: no two runs share a core). A failed
    node skips the nodes that need it and the others run on (`on_failed` hears of it at once);
    the run then raises: the first error itself in-process, else one naming every failure."""
    todo = [n for n in plan.nodes if store.find(n.stage, n.id) is None]
    for n in plan.nodes:
        if n not in todo and on_done:
            on_done(n, True)
    if executor == "ray":
        _execute_ray(todo, store, address, on_done)
    elif executor == "local":
        cores = cores_for(jobs) if pin else None
        _execute_local(todo, store, jobs, on_done, on_status, cores, on_failed)
    else:
        raise ConfigError(f"unknown executor {executor!r}; valid: local, ray")


DEPTH = {"collect": 0, "pretrain": 1, "freeze": 2, "render": 3, "ppo": 3, "eval": 4, "compare": 5}
"""How far down the stage graph a stage is: of the nodes ready to run, the deepest go first."""


def ready_in_order(pending: list[Node], store: Store, busy: Collection[str] = ()) -> list[Node]:
    """The nodes of `pending` whose parents are neither pending nor `busy` (running here), in
    the order the runner takes them: those another process is building last (a second
    `nerfrl run` on the store shares the work), then the deepest stage first, plan order among
    equals; so a finished run's evaluations come before the next run, and a study stopped
    early leaves whole chains."""
    waiting = {n.id for n in pending} | set(busy)
    ready = [n for n in pending if all(p.id not in waiting for p in n.inputs.values())]
    return sorted(ready, key=lambda n: (store.building(n.id), -DEPTH.get(n.stage, 0)))


def _execute_local(
    todo: list[Node],
    store: Store,
    jobs: int,
    on_done: DoneFn | None,
    on_status: StatusFn | None = None,
    cores: list[int] | None = None,
    on_failed: FailedFn | None = None,
) -> None:
    def built_elsewhere(pending: dict[str, Node]) -> None:
        """Drop the nodes another process has built meanwhile: their children are ready."""
        for n in [n for n in pending.values() if store.find(n.stage, n.id) is not None]:
            del pending[n.id]
            if on_done:
                on_done(n, True)

    pending = {n.id: n for n in todo}
    failed: dict[str, str] = {}

    def fail(node: Node, why: str) -> None:
        """Skip what needs `node`, run the rest."""
        failed[node.id] = why
        for n in [n for n in pending.values() if depends_on(n, failed)]:
            del pending[n.id]
        if on_failed:
            on_failed(node, why)

    if jobs <= 1 and cores is None:
        first: Exception | None = None
        while pending:
            built_elsewhere(pending)
            if not pending:
                break
            n = ready_in_order(list(pending.values()), store)[0]
            del pending[n.id]
            try:
                run_node(*_payload(n, store))
            except UserError:
                raise  # the user's to fix (a node's own check): nothing more is built
            except Exception as e:  # a bug: kept whole for --debug, raised at the end
                first = first or e
                fail(n, f"{type(e).__name__}: {e}")
                continue
            if on_done:
                on_done(n, False)
        if first is not None:
            raise first
        return
    running: dict[Future[str], Job] = {}
    free = list(cores) if cores is not None else []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        while pending or running:
            built_elsewhere(pending)
            busy = {j.node.id for j in running.values()}
            ready = ready_in_order(list(pending.values()), store, busy)
            for n in ready[: jobs - len(running)]:
                del pending[n.id]
                job = Job(n, free.pop(0) if cores is not None else None)
                running[pool.submit(_run_subprocess, job, *_payload(n, store))] = job
            if not running and pending:
                raise RuntimeError("plan has a cycle")  # cannot happen: nodes are topological
            if not running:
                break
            if on_status:
                on_status(list(running.values()))
            finished, _ = wait(running, timeout=STATUS_SECONDS, return_when=FIRST_COMPLETED)
            for fut in finished:
                job = running.pop(fut)
                if job.core is not None:
                    free.append(job.core)
                try:
                    fut.result()
                except RuntimeError as e:  # its process failed
                    fail(job.node, str(e))
                    continue
                if on_done:
                    on_done(job.node, False)
    if failed:
        raise RuntimeError("; ".join(failed.values()))


def _execute_ray(
    todo: list[Node],
    store: Store,
    address: str | None,
    on_done: DoneFn | None,
) -> None:
    """Each node is a Ray task; Ray orders them through the object refs of their inputs."""
    try:
        import ray
    except ImportError as e:
        raise ConfigError("--executor ray needs Ray: pip install -e '.[ray]'") from e
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(num_cpus=1)(_ray_node)
    refs: dict[str, Any] = {}
    for n in todo:
        deps = [refs[p.id] for p in n.inputs.values() if p.id in refs]
        refs[n.id] = task.remote(_payload(n, store), *deps)
    by_ref = {refs[n.id]: n for n in todo}
    remaining = list(by_ref)
    while remaining:
        done, remaining = ray.wait(remaining, num_returns=1)
        ray.get(done[0])
        if on_done:
            on_done(by_ref[done[0]], False)


def _ray_node(payload: tuple, *deps: str) -> str:
    """A Ray task body; ``deps`` are the parents' results, passed only to order the tasks."""
    return run_node(*payload)


def main(argv: list[str]) -> int:
    """The worker process's entry (`python -m nerfrl.experiment PAYLOAD`)."""
    store_root, stage, params, runtime, inputs = json.loads(argv[0])
    print(run_node(store_root, stage, params, runtime, inputs))
    return 0
