"""Monte Carlo sweeps: thousands of drawn scenarios, one compiled program per
team size, sharded over every device, written chunk by chunk and resumable.

    spec = mrmjax.sweep.parse_sweep("experiments/sweeps/small.toml")
    body = mrmjax.sweep.run_sweep(spec, "runs/small")      # summary.json body
    cols = mrmjax.sweep.load_columns("runs/small")         # per-scenario columns

From the command line: ``mrmjax sweep SWEEP.toml --out DIR [--resume]`` and
``mrmjax report DIR`` (:func:`sweep_main`, :func:`report_main`).
"""

from mrmjax.sweep._cli import report_main, sweep_main
from mrmjax.sweep._config import DEFAULTS, FAMILIES, SCHEMA, SweepError, SweepSpec, parse_sweep
from mrmjax.sweep._program import (
    SUMMARY_FIELDS, Program, program, steps_per_scenario, summarize_batch, tracking_save, trajectory_one, trajectory_program)
from mrmjax.sweep._run import Progress, plan, run_sweep
from mrmjax.sweep._sample import Draw, draw_one, draw_scenarios
from mrmjax.sweep._stats import describe, healthy, summary
from mrmjax.sweep._store import load_chunks, load_columns, load_trajectories, read_manifest

__all__ = [
    "DEFAULTS", "FAMILIES", "SCHEMA", "SUMMARY_FIELDS", "Draw", "Program", "Progress", "SweepError", "SweepSpec",
    "describe", "draw_one", "draw_scenarios", "healthy", "load_chunks", "load_columns", "parse_sweep", "plan",
    "program", "read_manifest", "report_main", "run_sweep", "steps_per_scenario", "summarize_batch", "summary",
    "sweep_main", "tracking_save", "trajectory_one", "trajectory_program", "load_trajectories",
]
