"""Headline figures only (issue 5, ``make bench-quick``), in under 3 minutes on
a 2-core CPU; writes ``benchmarks/quick.json``.

    PYTHONPATH=. python benchmarks/quick.py [--out benchmarks/quick.json]

Figures: ``agent_steps_per_s_f32_c29`` and ``agent_steps_per_s_f64_c29``
(controller (29), Simulation 2's team, batch 4,096, fixed-step RK4 at 1e-3 s
after the stiff phase), ``scipy_speedup`` (mrmjax per-scenario throughput over
SciPy RK45's, both within 1e-4 m in X of a tight reference, Simulation 2 from
t = 1 s to 3 s), ``grad_over_forward``, ``compile_s_forward``, ``compile_s_grad``
(reverse-mode gradient of a tuning cost over a 1 s rollout). Also
``prototype_agent_steps_per_s_f32_c29``: the same work with the hot-path
prototype of ``_fast_rollout.py`` (closed form, fusion barriers, batch-minor
layout), which is NOT mrmjax's figure but what the proposed core changes buy.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax.numpy as jnp  # noqa: E402

import _measure  # noqa: E402
from _common import HERE, machine, write_json  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "quick.json")
    ap.add_argument("--batch", type=int, default=4096, help="batch of the throughput figures")
    ap.add_argument("--scipy-batch", type=int, default=128, help="mrmjax batch of the SciPy comparison")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    log = lambda msg: print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", flush=True)
    res: dict = dict(machine=machine(), figures={}, details={})
    fig, det = res["figures"], res["details"]

    for name, dtype in (("f32", jnp.float32), ("f64", jnp.float64)):
        r = _measure.throughput("c29", 4, args.batch, dtype, steps=100, repeats=3, min_total=0.0)
        fig[f"agent_steps_per_s_{name}_c29"] = r["agent_steps_per_s"]
        det[f"throughput_{name}_c29"] = r
        log(f"throughput {name}: {r['agent_steps_per_s']:.3g} agent-steps/s (compile {r['compile_s']:.1f} s)")

    # The hot-path prototype (benchmarks/_fast_rollout.py), same work, same run: not mrmjax's figure.
    r = _measure.prototype_throughput(args.batch, jnp.float32)
    det["prototype_throughput_f32_c29"] = r
    fig["prototype_agent_steps_per_s_f32_c29"] = r["agent_steps_per_s"]
    log(f"prototype f32: {r['agent_steps_per_s']:.3g} agent-steps/s (max |diff| vs mrmjax {r['max_abs_diff']:.1e})")

    r = _measure.scipy_comparison(batch=args.scipy_batch, n_check=2, repeats=2)
    det["scipy_comparison"] = r
    fig["scipy_speedup"] = r.get("scipy_speedup")
    log(f"scipy speedup: {fig['scipy_speedup']}")

    r = _measure.gradient_cost(horizon=1.0, batch=16, dtype=jnp.float64, repeats=3)
    det["gradient"] = r
    fig["grad_over_forward"] = r["grad_over_forward"]
    fig["compile_s_forward"] = r["compile_s_forward"]
    fig["compile_s_grad"] = r["compile_s_grad"]
    log(f"grad/forward {r['grad_over_forward']:.2f}, compile {r['compile_s_forward']:.1f} / {r['compile_s_grad']:.1f} s")

    res["wall_s"] = time.perf_counter() - t_start
    # The headline figures at the top level as well, as issue 5 names them.
    out = dict(fig, **res)
    write_json(args.out, out)
    log(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
