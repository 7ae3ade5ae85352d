"""Experiments as files: expand an ``experiments/*.toml`` into a graph of stages, run it, and
publish what it found.

The plan is a list of nodes (stage, config, input nodes) whose artifact ids are known before
anything runs, because an id depends only on parameters and input ids. Shared work is shared by
construction (one dataset per environment, one encoder per method, many ppo seeds on it), and
running the plan only computes what the store lacks, so an interrupted run resumes by rerunning.

  spec      what a file may say (keys, types, checks)
  plan      the file -> the graph of nodes
  execute   the graph -> artifacts (one process per job, optionally pinned; or Ray)
  estimate  the graph -> its expected duration on this machine, from a few seconds of timing
  results   the terminal tables and the published study (curve files, tables, figures)
"""

from nerfrl.experiment.estimate import estimate
from nerfrl.experiment.execute import STATUS_SECONDS, Job, cores_for, execute, run_node
from nerfrl.experiment.plan import Node, Plan, expand, load_plan
from nerfrl.experiment.results import (
    encoder_rows,
    geometry_rows,
    plan_table,
    publish,
    result_tables,
    summary_rows,
)
from nerfrl.experiment.spec import Experiment

__all__ = [
    "STATUS_SECONDS",
    "Experiment",
    "Job",
    "Node",
    "Plan",
    "cores_for",
    "encoder_rows",
    "estimate",
    "execute",
    "expand",
    "geometry_rows",
    "load_plan",
    "plan_table",
    "publish",
    "result_tables",
    "run_node",
    "summary_rows",
]
