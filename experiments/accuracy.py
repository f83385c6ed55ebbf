"""Accuracy of the default integrator on the paper's scenarios.

For each scenario: the default adaptive run against the same run with a 4×
tighter tolerance and step cap (``Adaptive.refined(4)``), max over the horizon
of |ΔX| (|Δv̂| for Simulation 1), where it peaks, and the same with a 16×
tighter run to estimate the order of convergence. Also the fixed-step RK4
convergence of the observer alone, which sets the floor.

    python experiments/accuracy.py [--horizon 20] [--out out/accuracy.json]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax


def _run(sc, integrator, horizon):
    t = time.perf_counter()
    sol = mrmjax.simulate(sc.params, sc.state0, horizon, save_every=sc.save_every, integrator=integrator)
    jax.block_until_ready(sol)
    return sol, time.perf_counter() - t


def _diff(a, b, key):
    d = np.abs(np.asarray(a.ys[key]) - np.asarray(b.ys[key])).reshape(len(a.ts), -1).max(-1)
    ts = np.asarray(a.ts)
    return {"max": float(d.max()), "t_of_max": float(ts[d.argmax()]),
            "max_t_lt_3": float(d[ts < 3].max()), "max_t_gt_6": float(d[ts > 6].max()), "end": float(d[-1])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--out", default="out/accuracy.json")
    ap.add_argument("--scenarios", nargs="*", default=list(mrmjax.BUILTIN))
    args = ap.parse_args()
    report = {}
    for name in args.scenarios:
        sc = mrmjax.load_scenario(name)
        key = "vhat" if sc.params.controller == "observer" else "X"
        runs = {f: _run(sc, sc.integrator.refined(f) if f > 1 else sc.integrator, args.horizon) for f in (1, 4, 16)}
        d4, d16 = _diff(runs[1][0], runs[4][0], key), _diff(runs[4][0], runs[16][0], key)
        order = float(np.log(d4["max"] / d16["max"]) / np.log(4)) if d16["max"] > 0 else None
        report[name] = {"compared": key, "default_vs_4x": d4, "4x_vs_16x": d16, "observed_order": order,
                        "steps": {f: int(r[0].health.accepted_steps) for f, r in runs.items()},
                        "rejected": {f: int(r[0].health.rejected_steps) for f, r in runs.items()},
                        "wall_s_incl_compile": {f: round(r[1], 2) for f, r in runs.items()}}
        print(name, json.dumps(report[name]), flush=True)

    # The floor: the observer alone at fixed steps against a 1/64 finer run.
    sc = mrmjax.load_scenario("sim1a")
    dts = [1e-3, 2.5e-4, 6.25e-5]
    sols = {dt: _run(sc, mrmjax.RK4(dt=dt), args.horizon)[0] for dt in dts + [1.5625e-5]}
    ref = sols[1.5625e-5]
    report["observer_fixed_step_vs_1.5625e-5"] = {str(dt): _diff(sols[dt], ref, "vhat") for dt in dts}
    print("observer fixed steps", json.dumps(report["observer_fixed_step_vs_1.5625e-5"]))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
