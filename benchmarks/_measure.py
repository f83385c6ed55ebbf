"""The measurements both ``quick.py`` and ``run.py`` make. Each returns a plain
dict (JSON-ready): medians with their spread, compile time apart."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax
import _closed_form as cf
import _peers
from _common import (WARM, batched_rollout, block, compile_fn, error_save, flops_of, library_step, perturbed,
                     per_device, shard_batch, stats, time_call, warm_state, x_save)


def _rate(work: float, t: dict) -> dict:
    """A rate ``work / seconds`` with the spread of the timing samples."""
    return dict(median=work / t["median"], min=work / t["max"], max=work / t["min"], n=t["n"])


# -- throughput ----------------------------------------------------------------------------
def throughput(controller: str = "c29", n: int = 4, batch: int = 4096, dtype=jnp.float32, steps: int = 100,
               dt: float | None = None, repeats: int = 3, min_total: float = 0.5, devices: int = 1) -> dict:
    """Agent-steps per second of the fixed-step RK4 rollout
    (``mrmjax.rollout_batch``) of ``batch`` perturbed scenarios of ``n`` agents, from the post-stiff state;
    the rollout records each agent's tracking error every 100 steps.

    ``devices > 1``: the batch is sharded over that many devices (a one-axis
    ``Mesh``, parameters replicated), one partition per device."""
    params, s = warm_state(n, controller, dtype)
    states = perturbed(s, batch)
    if devices > 1:
        params, states = shard_batch(params, states, devices)
    dt = dt or WARM[controller][2]
    horizon = steps * dt
    save_every = horizon / max(1, steps // 100)
    fn = batched_rollout(horizon, dt, save_every)
    compiled, c_s = compile_fn(fn, params, states)
    t = time_call(compiled, params, states, repeats=repeats, min_total=min_total)
    sol = compiled(params, states)
    work = batch * n * steps
    return dict(controller=controller, n_agents=n, batch=batch, dtype=jnp.dtype(dtype).name, steps=steps, dt=dt,
                devices=devices, seconds=t, compile_s=c_s, agent_steps_per_s=_rate(work, t)["median"], agent_steps_per_s_spread=_rate(work, t),
                all_finite=bool(~np.any(np.asarray(sol.health.nonfinite))))


def prototype_throughput(batch: int = 4096, dtype=jnp.float32, steps: int = 100, dt: float = 1e-3,
                         repeats: int = 3) -> dict:
    """:func:`throughput`'s work (c29, N = 4) with the hot-path prototype
    (``_fast_rollout``: closed form, fusion barriers, ``(N, B)`` layout),
    checked against ``mrmjax`` on the final error norms."""
    import _fast_rollout as fr

    params, s = warm_state(4, "c29", dtype)
    states = perturbed(s, batch)
    horizon = steps * dt
    p = jax.tree.map(lambda a: jnp.asarray(a, dtype), cf.params_dict(params, jnp, agents_first=True))
    y = tuple(a.T for a in cf.from_state(states, jnp))
    g = lambda p, y: fr.rollout(p, y, horizon, dt, horizon, barriers=True, agents_first=True)
    compiled, c_s = compile_fn(g, p, y)
    t = time_call(compiled, p, y, repeats=repeats)
    err = np.asarray(compiled(p, y)[1])[-1].T
    ref = jax.jit(batched_rollout(horizon, dt, horizon))(params, states)
    diff = float(np.max(np.abs(err - np.asarray(ref.ys)[:, -1])))
    return dict(batch=batch, dtype=jnp.dtype(dtype).name, steps=steps, dt=dt, seconds=t, compile_s=c_s,
                agent_steps_per_s=batch * 4 * steps / t["median"], max_abs_diff=diff)


def step_flops(controller: str = "c29", n: int = 4, batch: int = 1024, dtype=jnp.float32) -> dict:
    """Floating-point operations per agent-step (one RK4 step, four vector-field
    evaluations) from XLA's cost analysis of the step ``mrmjax.rollout_batch``
    takes (:func:`_common.library_step`)."""
    params, s = warm_state(n, controller, dtype)
    states = perturbed(s, batch)
    step, args = library_step(params, states, WARM[controller][2])
    compiled, _ = compile_fn(step, *args)
    flops = flops_of(compiled)
    t = time_call(compiled, *args, repeats=5, min_total=0.3)
    return dict(controller=controller, n_agents=n, batch=batch, dtype=jnp.dtype(dtype).name,
                flops_per_agent_step=None if flops is None else flops / (batch * n),
                single_step_agent_steps_per_s=batch * n / t["median"], single_step_seconds=t)


# -- accuracy against SciPy ------------------------------------------------------------------
def scipy_comparison(batch: int = 128, window: float = 2.0, save_every: float = 0.05, tol: float = 1e-4,
                     n_check: int = 3, dts=(5e-4, 4e-4, 3.125e-4, 2.5e-4, 1.25e-4, 6.25e-5),
                     located_dts=(2.5e-3, 2e-3, 1.25e-3, 1e-3, 5e-4, 2.5e-4),
                     rtols=(1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7, 5e-8, 1e-8),
                     ref_rtol: float = 1e-10, dtypes=(jnp.float64,), repeats: int = 2, numpy_batch: int = 0,
                     adaptive: bool = False, devices: int = 1) -> dict:
    """Simulation 2 from its state at t = 1 s over ``window`` seconds, at equal
    accuracy: every solver's X (every ``save_every``) within ``tol`` m of a
    DOP853 reference at ``ref_rtol`` on the first ``n_check`` scenarios of the batch.

    mrmjax, two fixed-step integrators: plain RK4 (``dts``) and RK4 that
    locates the observer's sign switches (``located_dts``,
    ``RK4(locate_switches=True)``); for each, the largest step that meets
    ``tol`` (at each step the ``dtypes`` in order: float32 first where given),
    the batch timed on one device. The faster per scenario is ``mrmjax``
    (and, with ``devices > 1``, is timed sharded over that many: the whole
    CPU). SciPy RK45 (``atol = rtol * 1e-3``): the loosest ``rtol`` that meets
    it, one scenario at a time; its time is the median over the ``n_check``
    scenarios. Both grids step by factors ≤ 2.5 (SciPy's down to 5e-8). With ``numpy_batch`` the
    vectorised NumPy RK4 peer is timed on that many scenarios at plain RK4's
    step; with ``adaptive`` mrmjax's own adaptive path too.
    """
    params, s0 = warm_state(4, "c29", jnp.float64)
    states64 = perturbed(s0, batch)
    n_check = min(n_check, batch)
    n_int = int(round(window / save_every))
    out: dict = dict(window_s=window, start_t=1.0, tol=tol, n_check=n_check, batch=batch,
                     reference=f"scipy DOP853 rtol {ref_rtol:g} atol {ref_rtol * 1e-2:g}")

    # Tight reference on the checked scenarios: SciPy DOP853 at rtol 1e-10
    # (it agrees with rtol 1e-12 to ~2e-9 m here).
    check = jax.tree.map(lambda a: a[:n_check], states64)
    pd = cf.params_dict(params)
    t_eval = np.arange(1, n_int + 1) * save_every
    t0 = time.perf_counter()
    refs = [_peers.scipy_solve(pd, cf.from_state(jax.tree.map(lambda a: a[m], check)), (0.0, window), t_eval,
                               ref_rtol, ref_rtol * 1e-2, method="DOP853") for m in range(n_check)]
    ref = np.stack([r["X"] for r in refs])
    out["ref_s"] = time.perf_counter() - t0

    # mrmjax, fixed steps, batch: each integrator at its largest passing step.
    tried, by_method = [], {}
    for method, grid in (("rk4", dts), ("rk4_located", located_dts)):
        for dt in grid:
            for dtype in dtypes:
                cast = lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
                p_d, st_d = jax.tree.map(cast, params), jax.tree.map(cast, states64)
                fn = batched_rollout(window, dt, save_every, save=x_save, locate_switches=method == "rk4_located")
                compiled, c_s = compile_fn(fn, p_d, st_d)
                t0 = time.perf_counter()
                sol = block(compiled(p_d, st_d))
                first = time.perf_counter() - t0
                err = float(np.max(np.abs(np.asarray(sol.ys, np.float64)[:n_check, 1:] - ref)))
                tried.append(dict(method=method, dt=dt, dtype=jnp.dtype(dtype).name, err=err, compile_s=c_s))
                if err <= tol:
                    t = time_call(compiled, p_d, st_d, repeats=repeats, warmup=False)
                    t = stats(t["samples"] + [first])
                    by_method[method] = dict(method=method, dt=dt, err=err, dtype=jnp.dtype(dtype).name,
                                             batch_seconds=t, compile_s=c_s, per_scenario_s=t["median"] / batch,
                                             scenarios_per_s=batch / t["median"],
                                             all_finite=bool(~np.any(np.asarray(sol.health.nonfinite))),
                                             _args=(fn, p_d, st_d))
                    break
            if method in by_method:
                break
    out["mrmjax_tried"] = tried
    if by_method:
        best = min(by_method.values(), key=lambda r: r["per_scenario_s"])
        fn, p_d, st_d = best["_args"]
        if devices > 1:  # one program per device on its shard, as the sweeps run
            call, c_s2 = per_device(fn, p_d, st_d, devices)
            t = time_call(call, repeats=repeats)
            out["mrmjax_whole_cpu"] = dict(method=best["method"], devices=devices, batch_seconds=t, compile_s=c_s2,
                                           per_scenario_s=t["median"] / batch)
        for r in by_method.values():
            del r["_args"]
        out["mrmjax"] = best
        out["mrmjax_by_method"] = by_method

    # SciPy RK45, one scenario at a time.
    tried = []
    for rtol in rtols:
        runs = [_peers.scipy_solve(pd, cf.from_state(jax.tree.map(lambda a: a[m], check)), (0.0, window), t_eval,
                                   rtol, rtol * 1e-3) for m in range(n_check)]
        err = max(float(np.max(np.abs(r["X"] - ref[m]))) for m, r in enumerate(runs))
        secs = [r["seconds"] for r in runs]
        tried.append(dict(rtol=rtol, err=err, median_s=float(np.median(secs)), nfev=[r["nfev"] for r in runs]))
        if err <= tol and all(r["success"] for r in runs):
            out["scipy"] = dict(rtol=rtol, atol=rtol * 1e-3, err=err, per_scenario_s=float(np.median(secs)),
                                seconds=dict(median=float(np.median(secs)), min=min(secs), max=max(secs), n=len(secs)),
                                nfev=[r["nfev"] for r in runs], scenarios_per_s=1.0 / float(np.median(secs)))
            break
    out["scipy_tried"] = tried

    if "mrmjax" in out and "scipy" in out:
        out["scipy_speedup"] = out["scipy"]["per_scenario_s"] / out["mrmjax"]["per_scenario_s"]
        out["scipy_speedup_by_method"] = {m: out["scipy"]["per_scenario_s"] / r["per_scenario_s"]
                                          for m, r in out["mrmjax_by_method"].items()}
        if "mrmjax_whole_cpu" in out:
            out["scipy_speedup_whole_cpu"] = out["scipy"]["per_scenario_s"] / out["mrmjax_whole_cpu"]["per_scenario_s"]

    if numpy_batch and "rk4" in out.get("mrmjax_by_method", {}):
        plain = out["mrmjax_by_method"]["rk4"]
        dt = plain["dt"]
        sub = jax.tree.map(lambda a: np.asarray(a)[:numpy_batch], states64)
        y0 = cf.from_state(sub)
        t0 = time.perf_counter()
        _, xs = _peers.numpy_rk4(pd, y0, window, dt, save_every)
        secs = time.perf_counter() - t0
        err = float(np.max(np.abs(np.moveaxis(xs, 0, 1)[:n_check] - ref)))
        out["numpy_rk4"] = dict(dt=dt, batch=numpy_batch, seconds=secs, per_scenario_s=secs / numpy_batch, err=err,
                                ratio_to_mrmjax_rk4=(secs / numpy_batch) / plain["per_scenario_s"],
                                ratio_to_mrmjax=(secs / numpy_batch) / out["mrmjax"]["per_scenario_s"])

    if adaptive:
        out["adaptive"] = _adaptive_peer(params, states64, window, save_every, ref, n_check, tol, out)
    return out


def _adaptive_peer(params, states, window, save_every, ref, n_check, tol, out) -> dict:
    """mrmjax's own adaptive path (Dormand-Prince + spectral step limit) on the
    same batch: the loosest ``h_max`` that meets ``tol``."""
    res = []
    for h_max in (5e-4, 2.5e-4, 1.25e-4):
        integ = mrmjax.Adaptive(h_max=h_max)
        fn = jax.vmap(lambda p, s: mrmjax.rollout(p, s, window, save_every=save_every, integrator=integ, save=x_save),
                      in_axes=(None, 0))
        compiled, c_s = compile_fn(fn, params, states)
        t0 = time.perf_counter()
        sol = block(compiled(params, states))
        secs = time.perf_counter() - t0
        err = float(np.max(np.abs(np.asarray(sol.ys)[:n_check, 1:] - ref)))
        res.append(dict(h_max=h_max, err=err, batch_seconds=secs, compile_s=c_s, per_scenario_s=secs / states.q.shape[0],
                        accepted_steps=int(np.max(np.asarray(sol.health.accepted_steps)))))
        if err <= tol:
            r = res[-1]
            if "rk4" in out.get("mrmjax_by_method", {}):
                r["ratio_to_mrmjax_rk4"] = r["per_scenario_s"] / out["mrmjax_by_method"]["rk4"]["per_scenario_s"]
            if "mrmjax" in out:
                r["ratio_to_mrmjax"] = r["per_scenario_s"] / out["mrmjax"]["per_scenario_s"]
            return dict(chosen=r, tried=res)
    return dict(chosen=None, tried=res)


def scipy_full_budget(budget_s: float = 60.0, horizon: float = 20.0, rtol: float = 1e-6) -> dict:
    """How far SciPy RK45 gets through the full Simulation 2 (from t = 0, stiff
    start and sliding observer) in ``budget_s`` seconds of wall time."""
    sc = mrmjax.load_scenario("sim2")
    pd = cf.params_dict(sc.params)
    y0 = cf.from_state(sc.state0)
    r = _peers.scipy_solve(pd, y0, (0.0, horizon), None, rtol, rtol * 1e-3, budget_s=budget_s)
    return dict(budget_s=budget_s, horizon=horizon, rtol=rtol, t_reached=r["t_reached"], nfev=r["nfev"],
                seconds=r["seconds"], finished=r["t_reached"] >= horizon)


# -- gradients -------------------------------------------------------------------------------
def gradient_cost(horizon: float = 1.0, batch: int = 16, dtype=jnp.float64, dt: float = 1e-3, save_every: float = 0.05,
                  checkpoint: bool = False, repeats: int = 3, memory_budget: float | None = None) -> dict:
    """Reverse-mode gradient of a tuning cost (mean squared tracking error over
    the rollout and the batch) with respect to every gain, against the forward
    cost alone: times, their ratio, compile times, XLA's memory figures and,
    with ``checkpoint``, the checkpoint schedule (``memory_budget`` MiB, or
    None: the three levels)."""
    params, s = warm_state(4, "c29", dtype)
    states = perturbed(s, batch)
    integ = mrmjax.RK4(dt=dt, checkpoint=checkpoint, memory_budget=memory_budget)
    schedule = mrmjax.checkpoint_schedule(params, states, horizon, save_every=save_every, integrator=integ)

    def cost(gains, params, states):
        p = params.replace(gains=gains)
        sol = mrmjax.rollout_batch(p, states, horizon, save_every=save_every, integrator=integ, save=error_save)
        return jnp.mean(jnp.square(sol.ys))

    args = (params.gains, params, states)
    fwd, c_fwd = compile_fn(cost, *args)
    grd, c_grd = compile_fn(jax.grad(cost), *args)
    t_f = time_call(fwd, *args, repeats=repeats, min_total=0.5)
    t_g = time_call(grd, *args, repeats=repeats, min_total=0.5)
    g = grd(*args)
    finite = all(bool(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))

    def mem(c):
        try:
            m = c.memory_analysis()
            return dict(temp_bytes=int(m.temp_size_in_bytes), argument_bytes=int(m.argument_size_in_bytes),
                        output_bytes=int(m.output_size_in_bytes))
        except Exception:  # noqa: BLE001
            return None

    return dict(horizon=horizon, steps=int(round(horizon / dt)), batch=batch, dtype=jnp.dtype(dtype).name,
                checkpoint=checkpoint, forward_s=t_f, grad_s=t_g, grad_over_forward=t_g["median"] / t_f["median"],
                compile_s_forward=c_fwd, compile_s_grad=c_grd, memory_forward=mem(fwd), memory_grad=mem(grd),
                grad_finite=finite, memory_budget=memory_budget, schedule=[x["plan"] for x in schedule["segments"]],
                schedule_estimated_MiB=schedule["estimated_peak_bytes"] / 2**20)
