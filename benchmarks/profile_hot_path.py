"""Where the fixed-step rollout spends its time, and what the hot path
(``mrmjax/_closed_form.py``) buys over the generic pipeline, measured side by
side in one run.

    PYTHONPATH=. python benchmarks/profile_hot_path.py [--batch 4096] [--out benchmarks/profile.json]
    PYTHONPATH=. python benchmarks/profile_hot_path.py --hlo-only   # part 2 only, one RK4 step (~1 min)

1. **Stages** of the generic pipeline ``evaluate_generic`` (controller (29))
   timed apart on a batch: leader + observer, measurement (FK, Jacobian),
   controller law (with its ``jvp``), plant; one whole RK4 step; and the
   closed-form field that replaces them.
2. **Compiled code** of one RK4 step: XLA's flops per agent-step, the number
   of fusions, and how many ``sin``/``cos`` the optimised HLO holds against
   the number the program asks for (XLA's CPU fusion duplicates producers,
   transcendentals included, into every consumer fusion), for the generic
   pipeline, the library's hot path and the benchmark's NumPy/JAX twin
   :mod:`_closed_form` with and without fusion barriers.
3. **Variants** of the whole rollout (same work: batch of Simulation 2 teams
   after the stiff phase, RK4 at 1e-3 s, 100 steps, tracking error saved):
   ``mrmjax.rollout_batch`` (hot path, batch minor); ``vmap(mrmjax.rollout)``
   (hot path, batch major); the generic pipeline (before the hot path); and
   the bare prototypes of :mod:`_fast_rollout` (tuples of arrays, no health).
   Each variant's result is checked against ``rollout_batch``'s.
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax  # noqa: E402
import _closed_form as cf  # noqa: E402
import _fast_rollout as fr  # noqa: E402
from _common import (HERE, batched_rollout, compile_fn, error_save, flops_of, library_step, machine,  # noqa: E402
                     perturbed, time_call, warm_state, write_json)


def hlo_stats(compiled, agents: int) -> dict:
    txt = compiled.as_text()
    count = lambda op: len(re.findall(rf"\b{op}\(", txt))
    flops = flops_of(compiled)
    return dict(fusions=count("fusion"), sine=count("sine"), cosine=count("cosine"), divide=count("divide"),
                dot_fusions=txt.count("__ynn_fusion") + count("dot"),
                flops_per_agent=None if flops is None else flops / agents)


def _jaxpr_count(fn, *args, prims=("sin", "cos")) -> int:
    """``sin``/``cos`` the program asks for (before XLA), per traced call."""
    jaxpr = jax.make_jaxpr(fn)(*args)
    n = 0

    def subs(v):
        if hasattr(v, "eqns"):
            yield v
        elif hasattr(v, "jaxpr") and hasattr(v.jaxpr, "eqns"):
            yield v.jaxpr
        elif isinstance(v, (list, tuple)):
            for x in v:
                yield from subs(x)

    def walk(j):
        nonlocal n
        for eqn in j.eqns:
            if eqn.primitive.name in prims:
                n += 1
            for v in eqn.params.values():
                for sub in subs(v):
                    walk(sub)

    walk(jaxpr.jaxpr)
    return n


def stages(batch: int = 4096, dtype=jnp.float32) -> dict:
    """Time of each stage of the generic pipeline (``evaluate_generic``,
    vmapped over the batch), and of the closed-form field that replaces it
    for controller (29)."""
    params, s = warm_state(4, "c29", dtype)
    st = perturbed(s, batch)
    t = jnp.asarray(0.3, dtype)
    g, robot = params.gains, params.robot
    agents = batch * params.n_agents
    out = {}

    def observer_stage(st, t):
        lead = params.leader.derivatives(t, 1)
        vbar = mrmjax.consensus_error(params.graph, st.vhat, lead[1])
        return mrmjax.observer(st.vhat, st.xi, vbar, g.k1, g.k2, g.k3, params.sign_eps)

    def measure_stage(st, t):
        x, xdot = mrmjax.measure(params, st)
        lead = params.leader.derivatives(t, 1)
        return mrmjax.consensus_error(params.graph, x, lead[0]), mrmjax.consensus_error(params.graph, xdot, lead[1]), xdot

    obs = jax.jit(jax.vmap(observer_stage, in_axes=(0, None)))(st, t)
    meas = jax.jit(jax.vmap(measure_stage, in_axes=(0, None)))(st, t)

    def law_stage(st, dvhat, e, de, xdot):
        law = lambda *a: mrmjax.measured_velocity_law(robot, g, params.w0, params.mu0, *a)
        return jax.vmap(law)(st.q, st.qd, st.vhat, dvhat, st.ahat_k, st.ahat_d, e, de, xdot)

    law = jax.jit(jax.vmap(law_stage))(st, obs[0], *meas)

    def plant_stage(st, tau):
        return jax.vmap(lambda q, qd, tau_, ad: mrmjax.forward_dynamics(robot, q, qd, tau_, ad))(st.q, st.qd, tau, params.a_d)

    generic = params.replace(implementation="generic")
    f = lambda y, tt: mrmjax.evaluate(generic, y, tt)
    fast = lambda y, tt: mrmjax.evaluate(params, y, tt)  # the closed-form hot path for c29
    h = jnp.asarray(1e-3, dtype)
    pieces = {
        "observer (8)-(9)": (jax.vmap(observer_stage, in_axes=(0, None)), (st, t)),
        "measurement (4)-(5) + consensus errors": (jax.vmap(measure_stage, in_axes=(0, None)), (st, t)),
        "controller (26)-(30) with jvp": (jax.vmap(law_stage), (st, obs[0], *meas)),
        "plant (1)": (jax.vmap(plant_stage), (st, law[0])),
        "evaluate (whole vector field)": (jax.vmap(lambda y, tt: f(y, tt)[0], in_axes=(0, None)), (st, t)),
        "rk4_step (4 evaluations)": (jax.vmap(lambda y, tt: mrmjax.rk4_step(f, y, tt, h)[0], in_axes=(0, None)), (st, t)),
        "hot path: evaluate, closed form": (jax.vmap(lambda y, tt: fast(y, tt)[0], in_axes=(0, None)), (st, t)),
    }
    for name, (fn, args) in pieces.items():
        compiled, c_s = compile_fn(fn, *args)
        tm = time_call(compiled, *args, repeats=10, min_total=0.5)
        asked = _jaxpr_count(fn, *args)
        out[name] = dict(ns_per_agent=tm["median"] * 1e9 / agents, seconds=tm, compile_s=c_s,
                         trig_in_program=asked, **hlo_stats(compiled, agents))
    return dict(batch=batch, dtype=jnp.dtype(dtype).name, stages=out)


def hlo_rk4_step(batch: int = 4096, dtype=jnp.float32) -> dict:
    """XLA's view of ONE RK4 step, the generic pipeline and the library's hot
    path against the benchmark's closed form with and without fusion
    barriers: fusions, transcendentals kept in the optimised HLO against those
    the program asks for, flops per agent-step, and time."""
    params, s = warm_state(4, "c29", dtype)
    st = perturbed(s, batch)
    t, h = jnp.asarray(0.3, dtype), jnp.asarray(1e-3, dtype)
    agents = batch * params.n_agents
    generic = params.replace(implementation="generic")
    f = lambda y, tt: mrmjax.evaluate(generic, y, tt)
    p = jax.tree.map(lambda a: jnp.asarray(a, dtype), cf.params_dict(params, jnp, agents_first=True))
    y = tuple(a.T for a in cf.from_state(st, jnp))
    fb = cf.fusion_barrier
    cases = {
        "generic pipeline: vmap(rk4_step)": (jax.vmap(lambda y_, tt: mrmjax.rk4_step(f, y_, tt, h)[0], in_axes=(0, None)),
                                             (st, t)),
        "mrmjax hot path (rollout_batch's step)": library_step(params, st, 1e-3),
        "closed form, no barriers": (lambda p_, y_, tt: cf.rk4_step(jnp, p_, y_, tt, h, None, True, None)[0], (p, y, t)),
        "closed form, fusion barriers": (lambda p_, y_, tt: cf.rk4_step(jnp, p_, y_, tt, h, fb, True, fb)[0], (p, y, t)),
    }
    out = {}
    for name, (fn, args) in cases.items():
        compiled, c_s = compile_fn(fn, *args)
        tm = time_call(compiled, *args, repeats=10, min_total=0.5)
        out[name] = dict(ns_per_agent_step=tm["median"] * 1e9 / agents, compile_s=c_s,
                         trig_in_program=_jaxpr_count(fn, *args), **hlo_stats(compiled, agents))
    return dict(batch=batch, dtype=jnp.dtype(dtype).name, cases=out)


def variants(batch: int = 4096, dtype=jnp.float32, steps: int = 100, dt: float = 1e-3, repeats: int = 3) -> dict:
    """The whole rollout, ``mrmjax`` against the prototypes, in one run."""
    params, s = warm_state(4, "c29", dtype)
    st = perturbed(s, batch)
    horizon = steps * dt
    agents = batch * params.n_agents
    res = {}

    fn = batched_rollout(horizon, dt, horizon)
    compiled, c_s = compile_fn(fn, params, st)
    tm = time_call(compiled, params, st, repeats=repeats, min_total=0.0)
    ref = np.asarray(compiled(params, st).ys)[:, -1]  # (B, N) error norm at the end
    res["mrmjax.rollout_batch"] = dict(agent_steps_per_s=agents * steps / tm["median"], seconds=tm, compile_s=c_s,
                                       max_abs_diff=0.0)

    # The same hot path with the batch major: vmap(rollout), columns (B, N).
    one = lambda p, s_: mrmjax.rollout(p, s_, horizon, save_every=horizon, integrator=mrmjax.RK4(dt=dt), save=error_save)
    compiled, c_s = compile_fn(jax.vmap(one, in_axes=(None, 0)), params, st)
    tm = time_call(compiled, params, st, repeats=repeats, min_total=0.0)
    err = np.asarray(compiled(params, st).ys)[:, -1]
    res["vmap(mrmjax.rollout): batch major"] = dict(agent_steps_per_s=agents * steps / tm["median"], seconds=tm,
                                                    compile_s=c_s, max_abs_diff=float(np.max(np.abs(err - ref))))

    # Before the closed-form hot path: the generic pipeline (robot interface,
    # per-agent laws vmapped, (N, 2, 2) algebra; rollout_batch falls back to
    # vmap(rollout) for it), the same rollout otherwise.
    generic = params.replace(implementation="generic")
    compiled, c_s = compile_fn(batched_rollout(horizon, dt, horizon), generic, st)
    tm = time_call(compiled, generic, st, repeats=repeats, min_total=0.0)
    err = np.asarray(compiled(generic, st).ys)[:, -1]
    res["generic pipeline (before the hot path)"] = dict(agent_steps_per_s=agents * steps / tm["median"], seconds=tm,
                                                         compile_s=c_s, max_abs_diff=float(np.max(np.abs(err - ref))))

    y0 = cf.from_state(st, jnp)
    for name, bars, af, asum in (
            ("closed form (B, N)", False, False, False), ("closed form + fusion barriers (B, N)", True, False, False),
            ("closed form (N, B)", False, True, False), ("closed form + fusion barriers (N, B)", True, True, False),
            ("closed form + fusion barriers (N, B) + angle-sum trig", True, True, True)):
        p = jax.tree.map(lambda a: jnp.asarray(a, dtype), cf.params_dict(params, jnp, agents_first=af))
        y = tuple(a.T for a in y0) if af else y0
        g = lambda p, y, bars=bars, af=af, asum=asum: fr.rollout(p, y, horizon, dt, horizon, barriers=bars,
                                                                 agents_first=af, angle_sum=asum)
        compiled, c_s = compile_fn(g, p, y)
        tm = time_call(compiled, p, y, repeats=repeats, min_total=0.0)
        err = np.asarray(compiled(p, y)[1])[-1]
        err = err.T if af else err
        res[name] = dict(agent_steps_per_s=agents * steps / tm["median"], seconds=tm, compile_s=c_s,
                         max_abs_diff=float(np.max(np.abs(err - ref))))
    base = res["mrmjax.rollout_batch"]["agent_steps_per_s"]
    for r in res.values():
        r["speedup_vs_mrmjax"] = r["agent_steps_per_s"] / base
    return dict(batch=batch, dtype=jnp.dtype(dtype).name, steps=steps, dt=dt, variants=res)


def gradient_checkpointing(horizon: float = 1.0, batch: int = 16, dtype=jnp.float64, dt: float = 1e-3,
                           save_every: float = 0.05, repeats: int = 3) -> dict:
    """Gradient over forward of the library's vector field under three
    checkpointing policies of the RK4 rollout (same tuning cost as
    ``_measure.gradient_cost``): none, per save interval (what
    ``RK4(checkpoint=True)`` does) and per step (proposed)."""
    import _rollout_variants as rv
    from _common import error_save

    params, s = warm_state(4, "c29", dtype)
    st = perturbed(s, batch)
    out = {}
    for name, kw in (("none", {}), ("per interval", dict(interval_checkpoint=True)),
                     ("per step", dict(step_checkpoint=True)), ("per step + per interval",
                                                               dict(step_checkpoint=True, interval_checkpoint=True))):
        def cost(gains, params, st, kw=kw):
            p = params.replace(gains=gains)
            saved = jax.vmap(lambda y: rv.rollout_rk4(p, y, horizon, dt, save_every, error_save, **kw)[0])(st)
            return jnp.mean(jnp.square(saved))

        args = (params.gains, params, st)
        fwd, c_f = compile_fn(cost, *args)
        grd, c_g = compile_fn(jax.grad(cost), *args)
        t_f = time_call(fwd, *args, repeats=repeats, min_total=0.5)
        t_g = time_call(grd, *args, repeats=repeats, min_total=0.5)
        try:
            temp = int(grd.memory_analysis().temp_size_in_bytes)
        except Exception:  # noqa: BLE001
            temp = None
        out[name] = dict(forward_s=t_f, grad_s=t_g, grad_over_forward=t_g["median"] / t_f["median"],
                         compile_s_forward=c_f, compile_s_grad=c_g, grad_temp_bytes=temp)
    return dict(horizon=horizon, batch=batch, dtype=jnp.dtype(dtype).name, policies=out)


def gradient_variant(horizon: float = 1.0, batch: int = 16, dtype=jnp.float64, dt: float = 1e-3,
                     save_every: float = 0.05, repeats: int = 3) -> dict:
    """Gradient over forward for the fastest prototype (barriers, (N, B)),
    against the same tuning cost as ``_measure.gradient_cost``."""
    params, s = warm_state(4, "c29", dtype)
    st = perturbed(s, batch)
    p = jax.tree.map(lambda a: jnp.asarray(a, dtype), cf.params_dict(params, jnp, agents_first=True))
    y = tuple(a.T for a in cf.from_state(st, jnp))
    gain_keys = ("k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2")

    def cost(gains, p, y):
        p = dict(p, **gains)
        return jnp.mean(jnp.square(fr.rollout(p, y, horizon, dt, save_every, barriers=True, agents_first=True)[1]))

    gains = {k: p[k] for k in gain_keys}
    fwd, c_f = compile_fn(cost, gains, p, y)
    grd, c_g = compile_fn(jax.grad(cost), gains, p, y)
    t_f = time_call(fwd, gains, p, y, repeats=repeats, min_total=0.5)
    t_g = time_call(grd, gains, p, y, repeats=repeats, min_total=0.5)
    return dict(horizon=horizon, batch=batch, dtype=jnp.dtype(dtype).name, forward_s=t_f, grad_s=t_g,
                grad_over_forward=t_g["median"] / t_f["median"], compile_s_forward=c_f, compile_s_grad=c_g)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "profile.json")
    ap.add_argument("--hlo-only", action="store_true", help="only the compiled-code comparison of one RK4 step")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.hlo_only:
        res = dict(machine=machine(), hlo_rk4_step=hlo_rk4_step(args.batch, jnp.float32))
        write_json(args.out, res)
        for name, r in res["hlo_rk4_step"]["cases"].items():
            print(f"{name:30s} {r['ns_per_agent_step']:7.1f} ns/agent-step  flops {r['flops_per_agent']:.0f}  "
                  f"fusions {r['fusions']}  sin+cos in HLO {r['sine'] + r['cosine']} (program asks {r['trig_in_program']})")
        return res
    res = dict(machine=machine(), hlo_rk4_step=hlo_rk4_step(args.batch, jnp.float32),
               stages=stages(args.batch, jnp.float32))
    print(f"[{time.perf_counter() - t0:5.0f} s] stages", flush=True)
    res["variants_f32"] = variants(args.batch, jnp.float32)
    print(f"[{time.perf_counter() - t0:5.0f} s] variants f32", flush=True)
    res["variants_f64"] = variants(args.batch, jnp.float64)
    print(f"[{time.perf_counter() - t0:5.0f} s] variants f64", flush=True)
    res["gradient_prototype"] = gradient_variant()
    res["gradient_checkpointing"] = gradient_checkpointing()
    res["wall_s"] = time.perf_counter() - t0
    write_json(args.out, res)
    for key in ("variants_f32", "variants_f64"):
        for name, r in res[key]["variants"].items():
            print(f"{key[-3:]} {name:40s} {r['agent_steps_per_s']:10.3g} agent-steps/s  x{r['speedup_vs_mrmjax']:.2f}  "
                  f"diff {r['max_abs_diff']:.1e}")
    for name, r in res["stages"]["stages"].items():
        print(f"{name:42s} {r['ns_per_agent']:8.1f} ns/agent  flops {r['flops_per_agent']}  fusions {r['fusions']}  "
              f"sin+cos {r['sine'] + r['cosine']} (program {r['trig_in_program']})")
    for name, r in res["gradient_checkpointing"]["policies"].items():
        print(f"checkpoint {name:25s} grad/forward {r['grad_over_forward']:.2f}  compile grad {r['compile_s_grad']:.1f} s  "
              f"temp {r['grad_temp_bytes']}")
    g = res["gradient_prototype"]
    print(f"prototype grad/forward {g['grad_over_forward']:.2f}, compile {g['compile_s_forward']:.1f} / {g['compile_s_grad']:.1f} s")
    return res


if __name__ == "__main__":
    main()
