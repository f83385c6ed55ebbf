"""Headline figures only (``make bench-quick``), in under 3 minutes on
a 2-core CPU; writes ``benchmarks/quick.json``.

    PYTHONPATH=. python benchmarks/quick.py [--out benchmarks/quick.json]

Figures: ``agent_steps_per_s_f32_c29`` and ``agent_steps_per_s_f64_c29``
(controller (29), Simulation 2's team, batch 4,096, fixed-step RK4 at 1e-3 s
after the stiff phase, ``mrmjax.rollout_batch`` with the batch sharded over
one XLA CPU device per core: the whole CPU), with ``..._one_device`` beside
them (one core, what an unsharded ``jit`` gets); ``scipy_speedup`` (mrmjax
per-scenario throughput over SciPy RK45's, both within 1e-4 m in X of a tight
reference, Simulation 2 from t = 1 s to 3 s; one core each: mrmjax on one
device, SciPy's Python loop), ``scipy_speedup_whole_cpu`` (mrmjax's batch
sharded over every core); ``grad_over_forward``, ``compile_s_forward``,
``compile_s_grad`` (reverse-mode gradient of a tuning cost over a 1 s
rollout, batch 16, checkpointed as ``mrmjax tune`` runs it: within its
default memory budget, ``grad_memory_budget_MiB``), with the schedule chosen
(``grad_schedule``) and XLA's temporary memory of the gradient
(``grad_peak_MiB``); the same figures with ``_least_memory`` for the three
levels of ``RK4(checkpoint=True)`` without a budget. Also ``prototype_agent_steps_per_s_f32_c29``: the same work with the
benchmark-only prototype of ``_fast_rollout.py`` (closed form on tuples of
``(N, B)`` arrays, no health), one device: how far the library's hot path is
from a bare loop.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax.numpy as jnp  # noqa: E402

import _measure  # noqa: E402
from _common import HERE, devices_for, machine, use_every_core, write_json  # noqa: E402
import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax.tune import DEFAULTS  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "quick.json")
    ap.add_argument("--batch", type=int, default=4096, help="batch of the throughput figures")
    ap.add_argument("--scipy-batch", type=int, default=1024, help="mrmjax batch of the SciPy comparison")
    args = ap.parse_args(argv)

    use_every_core()
    t_start = time.perf_counter()
    log = lambda msg: print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", flush=True)
    res: dict = dict(machine=machine(), figures={}, details={})
    fig, det = res["figures"], res["details"]

    for name, dtype in (("f32", jnp.float32), ("f64", jnp.float64)):
        for devices, suffix in ((devices_for(args.batch), ""), (1, "_one_device")):
            r = _measure.throughput("c29", 4, args.batch, dtype, steps=100, repeats=3, min_total=0.0, devices=devices)
            fig[f"agent_steps_per_s_{name}_c29{suffix}"] = r["agent_steps_per_s"]
            det[f"throughput_{name}_c29{suffix}"] = r
            log(f"throughput {name} on {devices} device(s): {r['agent_steps_per_s']:.3g} agent-steps/s "
                f"(compile {r['compile_s']:.1f} s)")

    # The hot-path prototype (benchmarks/_fast_rollout.py), same work, same run: not mrmjax's figure.
    r = _measure.prototype_throughput(args.batch, jnp.float32)
    det["prototype_throughput_f32_c29"] = r
    fig["prototype_agent_steps_per_s_f32_c29"] = r["agent_steps_per_s"]
    log(f"prototype f32: {r['agent_steps_per_s']:.3g} agent-steps/s (max |diff| vs mrmjax {r['max_abs_diff']:.1e})")

    r = _measure.scipy_comparison(batch=args.scipy_batch, n_check=2, repeats=2, dtypes=(jnp.float32, jnp.float64),
                                  devices=devices_for(args.scipy_batch))
    det["scipy_comparison"] = r
    fig["scipy_speedup"] = r.get("scipy_speedup")
    fig["scipy_speedup_whole_cpu"] = r.get("scipy_speedup_whole_cpu")
    fig["scipy_speedup_plain_rk4"] = (r.get("scipy_speedup_by_method") or {}).get("rk4")
    log(f"scipy speedup: {fig['scipy_speedup']} with {(r.get('mrmjax') or {}).get('method')} (one core each; "
        f"mrmjax on the whole CPU: {fig['scipy_speedup_whole_cpu']}; plain RK4: {fig['scipy_speedup_plain_rk4']})")

    # As the tuner runs it: checkpointed within its default memory budget; and with the least memory (three levels).
    budget = DEFAULTS["integrator"]["memory_budget"]
    for key, mb in (("", budget), ("_least_memory", None)):
        r = _measure.gradient_cost(horizon=1.0, batch=16, dtype=jnp.float64, checkpoint=True, repeats=3, memory_budget=mb)
        det["gradient" + key] = r
        fig["grad_over_forward" + key] = r["grad_over_forward"]
        fig["compile_s_grad" + key] = r["compile_s_grad"]
        fig["grad_peak_MiB" + key] = (r["memory_grad"] or {}).get("temp_bytes", float("nan")) / 2**20
        fig["grad_schedule" + key] = "; ".join(r["schedule"])
        if not key:
            fig["compile_s_forward"] = r["compile_s_forward"]
            fig["grad_memory_budget_MiB"] = budget
        log(f"grad/forward {r['grad_over_forward']:.2f} ({fig['grad_schedule' + key]}; memory budget {mb} MiB, "
            f"XLA temp {fig['grad_peak_MiB' + key]:.1f} MiB), compile {r['compile_s_forward']:.1f} / "
            f"{r['compile_s_grad']:.1f} s")

    res["wall_s"] = time.perf_counter() - t_start
    # The headline figures at the top level as well, under their own names.
    out = dict(fig, **res)
    write_json(args.out, out)
    log(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
