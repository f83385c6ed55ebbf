"""The hand-written VJP of controller (29)'s closed form against JAX's
(issue 14 item 3; ``benchmarks/RESULTS.md``, "A hand-written VJP"), per RK4
step and for the whole gradient, interleaved rounds, CPU seconds.

    PYTHONPATH=. python benchmarks/hand_vjp_ab.py [--batch 64 16] [--rounds 5] [--sections step,rollout]

``step``: one RK4 step of the batch (``(N, B)`` columns, fusion barriers) in
a scan of ``K`` steps: the forward, and a rematerialised step's recompute +
VJP (what each step costs in the backward pass) under each derivative, with
XLA's kernel counts. ``rollout``: ``make bench-quick``'s gradient (1 s,
``memory_budget = 256``) under each, over the forward rollout.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import mrmjax  # noqa: E402
from mrmjax import _closed_form as cf  # noqa: E402
from mrmjax._integrate import fusion_barrier, rk4_step  # noqa: E402
from _common import perturbed, tracking_cost, warm_state  # noqa: E402
from gradient_profile import compiled, cpu_times, kernel_counts  # noqa: E402


def step_section(batch: int, k_steps: int, rounds: int) -> dict:
    params, s = warm_state(4, "c29", jnp.float64)
    y0 = {k: jnp.moveaxis(v, 0, -1) for k, v in cf.unpack(perturbed(s, batch)).items()}
    h = jnp.asarray(1e-3)
    ks = jnp.arange(k_steps, dtype=h.dtype)

    def step(g, y, t, hand):
        p = params.replace(gains=g)
        return rk4_step(lambda y_, t_: cf.c29_rates(p, y_, t_, hand_vjp=hand), y, t, h, fusion_barrier)[0]

    def forward(g, y):
        return jax.lax.scan(lambda y, k: (step(g, y, k * h, False), y), y, ks)

    def remat_vjp(hand):
        def run(g, ys, ybar):
            def body(c, x):
                gbar, ybar = c
                y, k = x
                dg, dy = jax.vjp(lambda g_, y_: step(g_, y_, k * h, hand), g, y)[1](ybar)
                return (jax.tree.map(jnp.add, gbar, dg), dy), None
            return jax.lax.scan(body, (jax.tree.map(jnp.zeros_like, g), ybar), (ys, ks), reverse=True)[0]
        return run

    g = params.gains
    f_c, _ = compiled(forward, g, y0)
    yk, ys = f_c(g, y0)
    progs = {"forward": (f_c, (g, y0))}
    for name, hand in (("remat + VJP, AD", False), ("remat + VJP, hand", True)):
        progs[name] = (compiled(remat_vjp(hand), g, ys, yk)[0], (g, ys, yk))
    ad, hd = (progs[k][0](*progs[k][1]) for k in ("remat + VJP, AD", "remat + VJP, hand"))
    rel = max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) for a, b in zip(jax.tree.leaves(ad), jax.tree.leaves(hd)))
    t = cpu_times({k: (lambda c=c, a=a: c(*a)) for k, (c, a) in progs.items()}, rounds)
    return dict(batch=batch, k_steps=k_steps, us_per_step={k: v / k_steps * 1e6 for k, v in t.items()},
                over_forward={k: v / t["forward"] for k, v in t.items()}, max_rel_diff=rel,
                kernels={k: kernel_counts(c) for k, (c, _) in progs.items()})


def rollout_section(batch: int, horizon: float, rounds: int, budget: float = 256.0) -> dict:
    """The gradient under JAX's derivative against the closed form's
    hand-written VJP (:data:`mrmjax._closed_form.HAND_VJP`)."""
    controller = "c29"
    params, s = warm_state(4, controller, jnp.float64)
    states = perturbed(s, batch)
    args = (params.gains, params, states)

    cost_for = lambda integ: tracking_cost(horizon, integ)

    module, flag = cf, "HAND_VJP"
    default = getattr(module, flag)
    progs, comp = {"forward": compiled(cost_for(mrmjax.RK4(dt=1e-3)), *args)[0]}, {}
    try:
        for name, hand in (("gradient, AD", False), ("gradient, hand VJP", True)):
            setattr(module, flag, hand)
            progs[name], comp[name] = compiled(jax.grad(cost_for(mrmjax.RK4(dt=1e-3, checkpoint=True,
                                                                            memory_budget=budget))), *args)
    finally:
        setattr(module, flag, default)
    ga, gh = progs["gradient, AD"](*args), progs["gradient, hand VJP"](*args)
    rel = max(abs(float(a) - float(b)) / max(abs(float(a)), 1e-300) for a, b in zip(jax.tree.leaves(ga), jax.tree.leaves(gh))
              if float(a) != 0.0)
    t = cpu_times({k: (lambda c=c: c(*args)) for k, c in progs.items()}, rounds)
    return dict(controller=controller, batch=batch, horizon=horizon, memory_budget=budget, cpu_s=t, compile_cpu_s=comp,
                over_forward={k: v / t["forward"] for k, v in t.items()}, max_rel_diff_gains=rel)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, nargs="*", default=[64, 16])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--k-steps", type=int, default=200)
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--sections", default="step,rollout", help="step, rollout")
    args = ap.parse_args(argv)
    print("load", os.getloadavg(), flush=True)
    for b in args.batch:
        if "step" in args.sections:
            r = step_section(b, args.k_steps, args.rounds)
            print(f"step, batch {b}: " + ", ".join(f"{k} {v:.1f} us ({r['over_forward'][k]:.2f}x)"
                                                  for k, v in r["us_per_step"].items())
                  + f"; kernels {r['kernels']}; max rel diff {r['max_rel_diff']:.1e}", flush=True)
        if "rollout" in args.sections:
            r = rollout_section(b, args.horizon, args.rounds)
            print(f"rollout, batch {b}, {args.horizon:g} s: " + ", ".join(f"{k} {v:.2f}x" for k, v in r["over_forward"].items())
                  + f"; compile {r['compile_cpu_s']}; max rel diff of the gains' gradient {r['max_rel_diff_gains']:.1e}",
                  flush=True)
    print("load", os.getloadavg(), flush=True)


if __name__ == "__main__":
    main()
