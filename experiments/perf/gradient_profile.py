"""Where the reverse-mode gradient's time goes; writes
``experiments/perf/gradient_profile.json`` (the measurement behind
``benchmarks/RESULTS.md``, "Where the gradient's time goes"). It uses the
benchmarks' helpers (``benchmarks/_common.py``).

    PYTHONPATH=. python experiments/perf/gradient_profile.py [--batch 64] [--horizon 1.0]

The cost is ``_measure.gradient_cost``'s (``make bench-quick``): mean squared
tracking error of a batch of perturbed Simulation 2 teams after the stiff
phase, float64, RK4 1e-3 s, samples every 0.05 s, gradient with respect to
every gain. Times are CPU seconds of this process (``time.process_time``,
see below), since the machine is
shared and wall time follows the load; XLA runs each of these programs on one
thread. Each figure is the least of ``--rounds`` rounds that interleave the
programs compared (contention only adds time).

* ``rollout``: forward, and the gradient under each checkpoint schedule
  (none, each step, each interval, each interval and step, the three levels),
  with XLA's temporary memory and :func:`mrmjax.solvers._rollout.checkpoint_schedule`'s
  estimate.
* ``step``: one RK4 step of the batch (the library's hot path, with its
  fusion barriers) in a scan of ``K`` steps: forward; the forward that also
  keeps the VJP residuals (``jax.vjp`` per step, residuals stacked); the
  transpose alone from those residuals; rematerialisation and VJP together
  (what a rematerialised step costs in the backward pass); the JVP with one
  tangent and with one per gain (``vmap``).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "benchmarks"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax  # noqa: E402
from mrmjax import _closed_form as cf  # noqa: E402
from mrmjax.solvers._integrate import fusion_barrier, rk4_step  # noqa: E402
from mrmjax.solvers._rollout import checkpoint_schedule  # noqa: E402
from _common import machine, perturbed, tracking_cost, warm_state, write_json  # noqa: E402

#: The schedules compared: (name, RK4 keyword arguments). The budgets force
#: the plan named (horizon 1 s, batch 64; ``plan`` in the output says which).
SCHEDULES = (("three levels (checkpoint=True, no budget)", dict(checkpoint=True)),
             ("no checkpointing", dict(checkpoint=False)))


def cpu_times(calls: dict, rounds: int, min_s: float = 0.3) -> dict:
    """Least CPU seconds per call of each ``calls[name]()`` (already
    compiled and warmed) over ``rounds`` rounds that take every call in turn
    (the other processes' load only ever adds time); each sample repeats its
    call until ``min_s`` CPU seconds have passed."""
    samples = {k: [] for k in calls}
    for _ in range(rounds):
        for k, fn in calls.items():
            n, t0 = 0, time.process_time()
            while True:
                jax.block_until_ready(fn())
                n += 1
                dt = time.process_time() - t0
                if dt >= min_s:
                    break
            samples[k].append(dt / n)
    return {k: min(v) for k, v in samples.items()}


def compiled(fn, *args):
    t0 = time.process_time()
    c = jax.jit(fn).lower(*args).compile()
    return c, time.process_time() - t0


def temp_mib(c) -> float | None:
    try:
        return c.memory_analysis().temp_size_in_bytes / 2**20
    except Exception:  # noqa: BLE001
        return None


def kernel_counts(c) -> dict:
    """Instructions of XLA's optimised program, by kind (one step's loop body:
    each fusion, reduction or conditional is one kernel launch per step)."""
    text = c.as_text()
    count = lambda pat: sum(line.count(pat) for line in text.splitlines() if "=" in line)
    return dict(fusion=count(" fusion("), reduce=count(" reduce("), conditional=count(" conditional("),
                all=sum(1 for line in text.splitlines() if " = " in line and not line.lstrip().startswith("ROOT")))


def rollout_section(batch: int, horizon: float, budgets: list[float], rounds: int, log, plain: bool = True) -> dict:
    params, s = warm_state(4, "c29", jnp.float64)
    states = perturbed(s, batch)
    args = (params.gains, params, states)
    schedules = list(SCHEDULES if plain else SCHEDULES[:1]) + [
        (f"memory_budget = {b:g} MiB", dict(checkpoint=True, memory_budget=b)) for b in budgets]

    cost_for = lambda integ: tracking_cost(horizon, integ)

    fwd, c_fwd = compiled(cost_for(mrmjax.RK4(dt=1e-3)), *args)
    calls, rows = {"forward": lambda: fwd(*args)}, {}
    for name, kw in schedules:
        integ = mrmjax.RK4(dt=1e-3, **kw)
        sch = checkpoint_schedule(params, states, horizon, save_every=0.05, integrator=integ)
        g, c_g = compiled(jax.grad(cost_for(integ)), *args)
        calls[name] = (lambda g=g: g(*args))
        if not rows:
            first = g  # the three levels: the reference gradient
        rows[name] = dict(plan=[x["plan"] for x in sch["segments"]], compile_cpu_s=c_g, temp_MiB=temp_mib(g),
                          estimated_MiB=sch["estimated_peak_bytes"] / 2**20)
        log(f"compiled gradient, {name}: {rows[name]['plan']} ({c_g:.1f} s CPU)")
    # Forward mode: jax.jacfwd over the seven gains controller (29) uses (vmapped tangents), no checkpointing.
    tuned = ("k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2")
    plain = cost_for(mrmjax.RK4(dt=1e-3))
    sub = lambda th, params, states: plain(params.gains.replace(**th), params, states)
    theta = {k: getattr(params.gains, k) for k in tuned}
    hand, cf.HAND_VJP = cf.HAND_VJP, False  # the hand-written VJP has no forward mode
    try:
        jf, c_jf = compiled(jax.jacfwd(sub), theta, params, states)
    finally:
        cf.HAND_VJP = hand
    gf, gr = jf(theta, params, states), first(*args)  # forward against reverse mode (three levels)
    name = f"forward mode (jacfwd, {len(tuned)} tangents)"
    calls[name] = lambda: jf(theta, params, states)
    rows[name] = dict(plan=["no remat"], compile_cpu_s=c_jf, temp_MiB=temp_mib(jf), estimated_MiB=None,
                      max_rel_diff_vs_reverse=max(abs(float(gf[k]) - float(getattr(gr, k))) / abs(float(getattr(gr, k)))
                                                 for k in tuned))
    log(f"compiled forward mode ({c_jf:.1f} s CPU)")
    t = cpu_times(calls, rounds)
    for name in rows:
        rows[name].update(cpu_s=t[name], over_forward=t[name] / t["forward"])
    return dict(batch=batch, horizon=horizon, steps=int(round(horizon / 1e-3)), forward_cpu_s=t["forward"],
                compile_cpu_s_forward=c_fwd, schedules=rows)


def step_section(batch: int, k_steps: int, rounds: int, log) -> dict:
    params, s = warm_state(4, "c29", jnp.float64)
    st = perturbed(s, batch)
    y0 = {k: jnp.moveaxis(v, 0, -1) for k, v in cf.unpack(st).items()}
    h = jnp.asarray(1e-3)
    ks = jnp.arange(k_steps, dtype=h.dtype)
    gains = params.gains
    tuned = ("k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2")

    def step(g, y, t):
        p = params.replace(gains=g)
        return rk4_step(lambda y_, t_: cf.c29_rates(p, y_, t_), y, t, h, fusion_barrier)[0]

    def forward(g, y):
        return jax.lax.scan(lambda y, k: (step(g, y, k * h), y), y, ks)

    def forward_keeping(g, y):  # the forward pass of an unrematerialised gradient: residuals kept
        def body(y, k):
            y1, pullback = jax.vjp(lambda g_, y_: step(g_, y_, k * h), g, y)
            return y1, pullback
        return jax.lax.scan(body, y, ks)

    def transpose(pullbacks, ybar):  # its backward pass, from the kept residuals
        def body(c, pb):
            gbar, ybar = c
            dg, dy = pb(ybar)
            return (jax.tree.map(jnp.add, gbar, dg), dy), None
        return jax.lax.scan(body, (jax.tree.map(jnp.zeros_like, gains), ybar), pullbacks, reverse=True)[0]

    def remat_vjp(g, ys, ybar):  # a rematerialised step's backward pass: recompute, linearise, transpose
        def body(c, x):
            gbar, ybar = c
            y, k = x
            dg, dy = jax.vjp(lambda g_, y_: step(g_, y_, k * h), g, y)[1](ybar)
            return (jax.tree.map(jnp.add, gbar, dg), dy), None
        return jax.lax.scan(body, (jax.tree.map(jnp.zeros_like, g), ybar), (ys, ks), reverse=True)[0]

    def remat_vjp_state(ys, ybar):  # the same with respect to the state only: no gain cotangents to reduce
        def body(ybar, x):
            y, k = x
            return jax.vjp(lambda y_: step(gains, y_, k * h), y)[1](ybar)[0], None
        return jax.lax.scan(body, ybar, (ys, ks), reverse=True)[0]

    def jvp_one(g, y):
        tg = jax.tree.map(lambda a: jnp.ones_like(a), g)
        return jax.lax.scan(lambda c, k: (jax.jvp(lambda g_, y_: step(g_, y_, k * h), (g, c[0]), (tg, c[1])), None),
                            (y, jax.tree.map(jnp.zeros_like, y)), ks)[0]

    def jvp_batched(g, y):  # one tangent per tuned gain, vmapped: forward mode's gradient
        n_t = len(tuned)
        tgs = jax.tree.map(lambda a: jnp.zeros((n_t,) + a.shape, a.dtype), g)
        tgs = tgs.replace(**{k: getattr(tgs, k).at[i].set(1.0) for i, k in enumerate(tuned)})

        def body(c, k):
            y, dys = c
            f = lambda g_, y_: step(g_, y_, k * h)
            y1 = f(g, y)
            dys = jax.vmap(lambda tg, dy: jax.jvp(f, (g, y), (tg, dy))[1])(tgs, dys)
            return (y1, dys), None
        dys0 = jax.tree.map(lambda a: jnp.zeros((n_t,) + a.shape, a.dtype), y)
        return jax.lax.scan(body, (y, dys0), ks)[0]

    f_c, c_f = compiled(forward, gains, y0)
    yk, ys = f_c(gains, y0)
    fk_c, c_fk = compiled(forward_keeping, gains, y0)
    _, pullbacks = fk_c(gains, y0)
    tr_c, c_tr = compiled(transpose, pullbacks, yk)
    rv_c, c_rv = compiled(remat_vjp, gains, ys, yk)
    rs_c, c_rs = compiled(remat_vjp_state, ys, yk)
    j1_c, c_j1 = compiled(jvp_one, gains, y0)
    jb_c, c_jb = compiled(jvp_batched, gains, y0)
    log("compiled the per-step programs")
    calls = {"forward": lambda: f_c(gains, y0), "forward keeping residuals": lambda: fk_c(gains, y0),
             "transpose from residuals": lambda: tr_c(pullbacks, yk), "remat + VJP": lambda: rv_c(gains, ys, yk),
             "remat + VJP, state only": lambda: rs_c(ys, yk),
             "JVP, one tangent": lambda: j1_c(gains, y0), f"JVP, {len(tuned)} tangents (vmap)": lambda: jb_c(gains, y0)}
    t = cpu_times(calls, rounds)
    res_bytes = sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(pullbacks)) / k_steps
    state_bytes = sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(y0))
    kernels = {name: kernel_counts(c) for name, c in (("forward", f_c), ("transpose", tr_c), ("remat + VJP", rv_c),
                                                       ("remat + VJP, state only", rs_c))}
    return dict(batch=batch, k_steps=k_steps, state_bytes=state_bytes, residual_bytes_per_step=res_bytes, kernels=kernels,
                compile_cpu_s=dict(forward=c_f, forward_keeping=c_fk, transpose=c_tr, remat_vjp=c_rv, remat_vjp_state=c_rs, jvp_one=c_j1,
                                   jvp_batched=c_jb),
                us_per_step={k: v / k_steps * 1e6 for k, v in t.items()},
                over_forward={k: v / t["forward"] for k, v in t.items()})


def tuner_section(batch: int, horizons: list[float], budgets: list, log) -> dict:
    """XLA's temporary memory and the compile time of ``mrmjax tune``'s
    gradient program (``experiments/tune/small.toml``: its step schedule from
    25 µs) against the horizon and the budget (None: the three levels)."""
    import dataclasses

    from mrmjax import tune

    cfg = tune.load_config(pathlib.Path(__file__).resolve().parents[1] / "experiments/tune/small.toml")
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(0), batch)
    rows = []
    for h in horizons:
        for b in budgets:
            integ = dataclasses.replace(cfg.integrator, memory_budget=b)
            sch = checkpoint_schedule(cfg.base.params, states, h, save_every=cfg.save_every, integrator=integ)
            loss = tune.make_loss(cfg, h, integ, cfg.save_every)
            c, c_s = compiled(jax.grad(lambda th, s: loss(th, s)[0]), theta, states)
            rows.append(dict(horizon=h, batch=batch, memory_budget=b, plan=[x["plan"] for x in sch["segments"]],
                             estimated_MiB=sch["estimated_peak_bytes"] / 2**20, temp_MiB=temp_mib(c), compile_cpu_s=c_s))
            log(f"tuner gradient, {h:g} s, budget {b}: {rows[-1]['plan']}, XLA temp {rows[-1]['temp_MiB']:.1f} MiB, "
                f"estimate {rows[-1]['estimated_MiB']:.1f} MiB, compile {c_s:.1f} s CPU")
    return dict(rows=rows)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "gradient_profile.json")
    ap.add_argument("--batch", type=int, nargs="*", default=[64, 16])
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--budgets", type=float, nargs="*", default=[256.0, 20.0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--k-steps", type=int, default=200)
    ap.add_argument("--sections", default="step,rollout,long,tuner")
    ap.add_argument("--long", type=float, default=20.0, help="horizon of the long section (batch: the first)")
    args = ap.parse_args(argv)
    sections = args.sections.split(",")
    t0 = time.perf_counter()
    log = lambda m: print(f"[{time.perf_counter() - t0:6.1f} s] {m}", flush=True)
    res = dict(machine=machine(), load_avg_start=list(os.getloadavg()), step={}, rollout={})
    for b in args.batch:
        if "step" in sections:
            res["step"][str(b)] = r = step_section(b, args.k_steps, args.rounds, log)
            log(f"step, batch {b}: " + ", ".join(f"{k} {v:.2f}x" for k, v in r["over_forward"].items()))
        if "rollout" in sections:
            res["rollout"][str(b)] = r = rollout_section(b, args.horizon, args.budgets, args.rounds, log)
            log(f"rollout, batch {b}: " + ", ".join(f"{k} {v['over_forward']:.2f}x" for k, v in r["schedules"].items()))
    if "long" in sections:
        res["long"] = r = rollout_section(args.batch[0], args.long, args.budgets[:1], 2, log, plain=False)
        log(f"rollout, {args.long:g} s: " + ", ".join(f"{k} {v['over_forward']:.2f}x" for k, v in r["schedules"].items()))
    if "tuner" in sections:
        res["tuner"] = tuner_section(args.batch[0], [1.0, args.long], [None, args.budgets[0]], log)
    res["load_avg_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - t0
    write_json(args.out, res)
    log(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
