"""float32 against float64 on the paper's scenarios.

Runs each scenario with the default integrator in both precisions and reports
max |ΔX| (|Δv̂| for Simulation 1) over the horizon, the end value, and health.

    python experiments/float32.py [--horizon 20] [--out out/float32.json]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax.numpy as jnp
import numpy as np

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--out", default="out/float32.json")
    ap.add_argument("--scenarios", nargs="*", default=list(mrmjax.BUILTIN))
    args = ap.parse_args()
    report = {}
    for name in args.scenarios:
        sols = {}
        for dt in (jnp.float64, jnp.float32):
            sc = mrmjax.load_scenario(name, dtype=dt, overrides={"horizon": args.horizon})
            sols[dt] = mrmjax.simulate(sc.params, sc.state0, sc.horizon, integrator=sc.integrator)
        key = "vhat" if sc.params.controller == "observer" else "X"
        a, b = (np.asarray(sols[d].ys[key], np.float64) for d in (jnp.float64, jnp.float32))
        d = np.abs(a - b).reshape(len(a), -1).max(-1)
        h32 = sols[jnp.float32].health
        report[name] = {"compared": key, "max": float(np.nanmax(d)), "end": float(d[-1]),
                        "t_of_max": float(np.nanargmax(d) * sc.save_every),
                        "float32_nonfinite": bool(h32.nonfinite), "float32_stalled": bool(h32.stalled),
                        "float32_steps": int(h32.accepted_steps),
                        "float64_steps": int(sols[jnp.float64].health.accepted_steps)}
        print(name, json.dumps(report[name]), flush=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
