"""The sampled sweep's acceptance check: a 512-scenario sweep over control period ×
delay × loss (``experiments/sweeps/implementation.toml``) runs within 2× of
the continuous sweep's throughput (``experiments/sweeps/small.toml``),
per plant sub-step (a continuous RK4 step, or a sampled run's plant RK4
sub-step), both in this process, one after the other, on the same device.

    PYTHONPATH=. python benchmarks/sweep_sampled.py [--n-scenarios 512] [--only sampled]

Throughput is agent-sub-steps per second of run time (compilation apart, as
``summary.json``'s ``timing``), and per CPU second of this process after the
first chunk (which holds the compilation); the process's CPU seconds and the
load average (``os.getloadavg``) before and after each sweep are printed
beside the wall times, since a shared machine inflates wall time. Exits 1 if the ratio is
above 2 or a sweep leaves a scenario incomplete.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
FILES = {"continuous": "small.toml", "sampled": "implementation.toml"}


def run(name: str, n_scenarios: int | None, tmp: str) -> dict:
    import tomllib

    import jax

    from mrmjax import sweep

    cfg = tomllib.loads((ROOT / "experiments" / "sweeps" / FILES[name]).read_text())
    if n_scenarios is not None:
        cfg["n_scenarios"] = n_scenarios
    spec = sweep.parse_sweep(cfg)
    marks = []  # (process CPU seconds, wall seconds, scenarios) after each chunk
    load0, c0, t0 = os.getloadavg(), time.process_time(), time.perf_counter()
    body = sweep.run_sweep(spec, f"{tmp}/{name}", progress=False, on_chunk=lambda s: marks.append(
        (time.process_time(), time.perf_counter(), s["stop"] - s["start"])))
    wall, cpu, load1 = time.perf_counter() - t0, time.process_time() - c0, os.getloadavg()
    tm = body["timing"]
    n = spec["n_agents"] * tm["rk4_steps_per_scenario"]  # agent-sub-steps per scenario
    # CPU throughput after the first chunk (which holds the compilation): robust to the machine's load.
    after = (sum(m[2] for m in marks[1:]) * n / (marks[-1][0] - marks[0][0])) if len(marks) > 1 else None
    return {"file": FILES[name], "n_complete": body["n_complete"], "n_nonfinite": body["n_nonfinite"],
            "n_diverged": body["n_diverged"], "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "compile_s": round(tm["compile_seconds"], 1), "run_s": round(tm["run_seconds"], 1),
            "substeps_per_scenario": tm["rk4_steps_per_scenario"],
            "agent_substeps_per_s": round(tm["agent_steps_per_second"]),
            "agent_substeps_per_cpu_s": None if after is None else round(after),
            "cpu_s_after_first_chunk": None if after is None else round(marks[-1][0] - marks[0][0], 1),
            "load_before": [round(x, 2) for x in load0], "load_after": [round(x, 2) for x in load1],
            "device": str(jax.devices()[0]), "by_control_period": body.get("by_control_period")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-scenarios", type=int, default=None, help="both sweeps' n_scenarios (default: the files', 512)")
    ap.add_argument("--only", choices=sorted(FILES), default=None)
    args = ap.parse_args(argv)
    names = [args.only] if args.only else ["continuous", "sampled"]
    with tempfile.TemporaryDirectory() as tmp:
        rows = {name: run(name, args.n_scenarios, tmp) for name in names}
    for name, r in rows.items():
        print(f"{name:>10}: " + ", ".join(f"{k} {v}" for k, v in r.items() if k != "by_control_period"), flush=True)
    out = {"rows": rows}
    ok = all(r["n_complete"] == (args.n_scenarios or 512) for r in rows.values())
    if len(rows) == 2:  # the acceptance: per wall second of run time, and per CPU second
        c, s = rows["continuous"], rows["sampled"]
        ratio = c["agent_substeps_per_s"] / s["agent_substeps_per_s"]
        out.update(continuous_over_sampled_wall=round(ratio, 3), within_2x=ratio <= 2.0)
        if c["agent_substeps_per_cpu_s"] and s["agent_substeps_per_cpu_s"]:
            out["continuous_over_sampled_cpu"] = round(c["agent_substeps_per_cpu_s"] / s["agent_substeps_per_cpu_s"], 3)
        ok = ok and ratio <= 2.0
    out["ok"] = ok
    print(json.dumps(out, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
