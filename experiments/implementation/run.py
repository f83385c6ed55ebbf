"""What happens to the paper's controllers when they run as firmware does
(spec section 10; docs/implementation.md).

    python experiments/implementation/run.py [--quick] [--out DIR]

writes ``results.json`` and the figures into ``experiments/implementation/results/``
(``--quick``: ``results_quick/``, fewer periods and a shorter horizon). Parts:

* **onset**: Simulation 2 from Table 1 at 1e-3, 1e-4, 2.5e-5 s, the first 20 ms
  saved finely: when the state leaves ``|q| < 1e3`` (spec section 10's claim).
* **period**: Simulations 2 (controller (29)) and 3 (controller (43)), each with a
  set of *variants* (the paper's gains and Table 1 start; torque limits; the
  gentle start of ``examples/gentle_sim2.toml``; smaller adaptation gains;
  smaller control gains; the tuned gains of ``experiments/tune/results/``),
  against the control period (1e-4 s to 1e-2 s, 1-2-5 steps, plus 2.5e-5 and
  5e-5) and the continuous model (the scenario's own integrator). Gains, limits
  and initial states are values: one compiled program per (controller,
  period) runs every variant (``vmap``).
* **delay**: at 1 kHz, the variants that converge there, one-way delay on every
  edge 0..32 samples (one program: the ring buffer sized for the largest).
* **delay_map**: ``gentle, adaptation x0.01`` (it tracks at every period),
  one-way delay 0-32 ms against the period 1e-4 to 1e-2 s.
* **noise**: at 1 kHz, the same variants with encoder quantization
  ``2π/4096`` or ``2π/65536`` and velocity noise, and 1 %, 5 %, 10 % packet
  loss, three seeds each.
* **tuned**: ``tuned_gains.py`` (into ``OUT/tuned_1khz/``): controller (29) tuned
  with ``mrmjax tune`` for ``examples/gentle_1khz.toml`` (1 kHz, noise, delay,
  loss), against the paper's and the continuous-tuned gains on held-out 1 kHz
  noisy runs.

Every run is float64 on the CPU. Tracking error: ``max_i |X_i − X0|`` (m).
Status: ``diverged`` (non-finite, ``Health.nonfinite``, or ``|q| > 1e3`` at a
save), ``tracks`` (RMS error over the last 20 % of the horizon < ``TRACKS`` m;
the continuous runs end at 0.02-0.06 m, still oscillating), else ``bounded``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import time
import tomllib

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
GENTLE = ROOT / "examples" / "gentle_sim2.toml"
TUNED = {"c29": ROOT / "experiments/tune/results/paper_c29/tuned.toml",
         "c43": ROOT / "experiments/tune/results/paper_c43/tuned.toml"}
SCENARIO = {"c29": "sim2", "c43": "sim3"}
TRACKS = 0.1          # m: RMS tracking error over the last LATE of the horizon below which a run "tracks"
LATE = 0.2            # fraction of the horizon at its end over which the late RMS error is taken
DIVERGED_Q = 1e3      # rad: |q| above this at a save counts as diverged (docs/implementation.md)
SAVE = 1e-3           # s: save interval of the period runs (every period divides or is divided by it)
PLANT_H = 2.5e-4      # s: largest plant sub-step (substeps = max(4, T_s / PLANT_H))
#: The continuous reference: fixed-step RK4 through the stiff start (the schedules of
#: experiments/convergence.py, spec section 7), vmapped over the variants.
CONTINUOUS = {"c29": mrmjax.RK4(dt=1e-3, schedule=((1.0, 2.5e-5),)),
              "c43": mrmjax.RK4(dt=5e-4, schedule=((1.0, 6.25e-6), (2.0, 5e-5)))}
ADAPT = ("gamma1", "gamma2", "gamma3", "gamma4")
CONTROL = ("k4", "k5", "k6", "alpha")
#: The delay map: one variant that tracks at every period, delays in milliseconds.
MAP_VARIANT = "gentle, adaptation x0.01"
MAP_DELAYS_MS = (0, 1, 2, 4, 8, 16, 32)
FULL = dict(periods=(2.5e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2), horizon=10.0,
            times=(0.1, 0.5, 1.0, 2.0, 5.0, 10.0), delays=(0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32), seeds=3,
            map_delays_ms=MAP_DELAYS_MS)
QUICK = dict(periods=(2.5e-5, 1e-4, 1e-3, 1e-2), horizon=2.0, times=(0.1, 0.5, 1.0, 2.0),
             delays=(0, 1, 2, 4, 8), seeds=1, map_delays_ms=(0, 4, 16))


# -- variants --------------------------------------------------------------------------
def _gentle_initial() -> dict:
    return tomllib.loads(GENTLE.read_text())["initial"]


def _scale(gains: mrmjax.Gains, names, factor: float) -> mrmjax.Gains:
    """``gains`` with each of ``names`` multiplied by ``factor``."""
    return gains.replace(**{n: getattr(gains, n) * factor for n in names})


def variants(controller: str) -> dict:
    """name -> (Params without sampling, State): each a value of the same program.
    ``tau_max`` is always set (1e300 where there is no limit) so every variant
    has the same structure."""
    name = SCENARIO[controller]
    table1 = mrmjax.load_scenario(name)
    gentle = mrmjax.load_scenario(name, overrides={"initial": _gentle_initial()})
    tuned = mrmjax.load_scenario(str(TUNED[controller])) if TUNED[controller].exists() else None
    n, nq = table1.state0.q.shape
    lim = lambda v: jnp.full((n, nq), v, jnp.float64)
    p1, s1, g = table1.params, table1.state0, table1.params.gains
    out = {
        "paper": (p1.replace(tau_max=lim(1e300)), s1),
        "tau_max 1e3": (p1.replace(tau_max=lim(1e3)), s1),
        "tau_max 1e2": (p1.replace(tau_max=lim(1e2)), s1),
        "adaptation x0.1": (p1.replace(gains=_scale(g, ADAPT, 0.1), tau_max=lim(1e300)), s1),
        "adaptation x0.01": (p1.replace(gains=_scale(g, ADAPT, 0.01), tau_max=lim(1e300)), s1),
        "control x0.3": (p1.replace(gains=_scale(g, CONTROL, 0.3), tau_max=lim(1e300)), s1),
        "adaptation x0.01, tau_max 1e2": (p1.replace(gains=_scale(g, ADAPT, 0.01), tau_max=lim(1e2)), s1),
        "gentle start": (gentle.params.replace(tau_max=lim(1e300)), gentle.state0),
        "gentle, adaptation x0.01": (gentle.params.replace(gains=_scale(g, ADAPT, 0.01), tau_max=lim(1e300)),
                                     gentle.state0),
        "gentle, control x0.3": (gentle.params.replace(gains=_scale(g, CONTROL, 0.3), tau_max=lim(1e300)),
                                 gentle.state0),
        "gentle, tau_max 1e2": (gentle.params.replace(tau_max=lim(1e2)), gentle.state0),
    }
    if tuned is not None:
        out["tuned"] = (p1.replace(gains=tuned.params.gains, tau_max=lim(1e300)), s1)
        out["tuned, gentle start"] = (gentle.params.replace(gains=tuned.params.gains, tau_max=lim(1e300)),
                                      gentle.state0)
    return out


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


# -- what every run records --------------------------------------------------------------
def _record(params, state, t, tau):
    x, _ = mrmjax.measure(params, state)
    x0 = params.leader.derivatives(t, 0)[0]
    return dict(err=jnp.linalg.norm(x - x0, axis=-1), qmax=jnp.max(jnp.abs(state.q), -1),
                tau=jnp.max(jnp.abs(tau), -1))


def save_sampled(params, state, t, tau):
    return _record(params, state, t, tau)


def save_continuous(params, state, t):
    _, aux = mrmjax.system_for(params).state.rates(state, t)
    return _record(params, state, t, aux.tau)


def _substeps(period: float) -> int:
    return max(4, round(period / PLANT_H))


def _run_batch(params, states, horizon, save_every, integrator=None):
    save = save_continuous if integrator is not None else save_sampled
    f = jax.jit(jax.vmap(lambda p, s: mrmjax.rollout(p, s, horizon, save_every=save_every, save=save,
                                                     **({} if integrator is None else dict(integrator=integrator)))))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(f(params, states))
    return sol, time.perf_counter() - t0


def summarise(sol, b: int, times, horizon: float, limited: bool) -> dict:
    """One batch member's numbers."""
    ts = np.asarray(sol.ts)[b]
    err = np.asarray(sol.ys["err"][b]).max(-1)          # (T,) worst agent
    qmax = np.asarray(sol.ys["qmax"][b]).max(-1)
    tau = np.asarray(sol.ys["tau"][b]).max(-1)
    bad = ~np.isfinite(err) | ~np.isfinite(qmax) | (qmax > DIVERGED_Q)
    nonfinite = bool(np.asarray(sol.health.nonfinite)[b])
    diverged = nonfinite or bool(bad.any())
    t_div = float(ts[np.argmax(bad)]) if bad.any() else None
    at = {f"{t:g}": (float(err[np.argmin(np.abs(ts - t))]) if not diverged or t < (t_div or 0) else None)
          for t in times}
    final = None if diverged else float(err[-1])
    late = ts >= min(0.5, horizon / 2)
    rms = None if diverged else float(np.sqrt(np.mean(err[ts >= (1 - LATE) * horizon - 1e-9] ** 2)))
    out = dict(status="diverged" if diverged else ("tracks" if rms < TRACKS else "bounded"),
               nonfinite=nonfinite, t_diverged=t_div, err=at, err_final=final, err_rms_late=rms,
               err_last_second_max=None if diverged else float(err[ts >= horizon - min(1.0, horizon / 2)].max()),
               peak_torque=float(np.asarray(sol.health.peak_torque)[b].max()),
               peak_torque_late=None if diverged else float(tau[late].max()))
    if limited:
        out["saturated_fraction"] = float(np.asarray(sol.health.saturated)[b].mean())
    return out


# -- parts -------------------------------------------------------------------------------
def onset(log) -> dict:
    """Simulation 2 from Table 1: when the sampled state leaves |q| < 1e3."""
    sc = mrmjax.load_scenario("sim2")
    out = {}
    for period in (1e-3, 1e-4, 2.5e-5):
        every = min(period, 2.5e-4)
        p = sc.params.replace(sampling=mrmjax.sampling(4, "c29", period))
        t0 = time.perf_counter()
        sol = jax.block_until_ready(jax.jit(lambda p, s: mrmjax.rollout(p, s, 0.02, save_every=every,
                                                                         save=save_sampled))(p, sc.state0))
        ts, q = np.asarray(sol.ts), np.asarray(sol.ys["qmax"]).max(-1)
        bad = ~np.isfinite(q) | (q > DIVERGED_Q)
        out[f"{period:g}"] = dict(t_left_q_1e3=float(ts[np.argmax(bad)]) if bad.any() else None,
                                  nonfinite_at_20ms=bool(sol.health.nonfinite), save_every=every,
                                  qmax_at=dict(zip([f"{t:g}" for t in ts[::max(1, len(ts) // 10)]],
                                                   map(float, q[::max(1, len(ts) // 10)]))))
        log(f"onset T_s={period:g}: |q|>1e3 at {out[f'{period:g}']['t_left_q_1e3']} s "
            f"({time.perf_counter() - t0:.1f} s)")
    return out


#: Worst-agent tracking error every 10 ms, "controller|period" (or "|continuous") -> (variants, T).
SERIES: dict = {}


def _series(sol) -> np.ndarray:
    return np.asarray(sol.ys["err"]).max(-1)[:, ::10].astype(np.float32)


def period_map(cfg, log) -> dict:
    out = {}
    for controller in ("c29", "c43"):
        var = variants(controller)
        names = list(var)
        params = _stack([p for p, _ in var.values()])
        states = _stack([s for _, s in var.values()])
        res = {"variants": names, "continuous": {}, "sampled": {}}
        integ = CONTINUOUS[controller]
        sol, wall = _run_batch(params, states, cfg["horizon"], SAVE, integrator=integ)
        res["continuous"] = {v: summarise(sol, b, cfg["times"], cfg["horizon"], "tau_max" in v)
                             for b, v in enumerate(names)}
        res["continuous_wall_s"] = wall
        SERIES[f"{controller}|continuous"] = _series(sol)
        log(f"{controller} continuous ({wall:.1f} s): " + ", ".join(f"{v}: {r['status']}"
                                                                     for v, r in res["continuous"].items()))
        for period in cfg["periods"]:
            smp = mrmjax.sampling(4, controller, period, substeps=_substeps(period))
            ps = params.replace(sampling=jax.tree.map(lambda a: jnp.broadcast_to(a, (len(names),) + a.shape), smp))
            sol, wall = _run_batch(ps, states, cfg["horizon"], SAVE)
            res["sampled"][f"{period:g}"] = {v: summarise(sol, b, cfg["times"], cfg["horizon"], "tau_max" in v)
                                             for b, v in enumerate(names)}
            res["sampled"][f"{period:g}"]["_wall_s"] = wall
            SERIES[f"{controller}|{period:g}"] = _series(sol)
            log(f"{controller} T_s={period:g} ({wall:.1f} s): " + ", ".join(
                f"{v}: {r['status']}" for v, r in res["sampled"][f"{period:g}"].items() if v != "_wall_s"))
        out[controller] = res
    return out


def workable(res_c: dict, k: int = 4) -> list[str]:
    """Up to ``k`` variants converged at 1 kHz: those from Table 1's start
    first (what made the paper's start implementable), then the gentle
    starts, each group by final error."""
    at = res_c["sampled"].get("0.001", {})
    ok = [("gentle" in v, r["err_rms_late"], v) for v, r in at.items() if v != "_wall_s" and r["status"] == "tracks"]
    return [v for *_, v in sorted(ok)[:k]]


def delay_sweep(cfg, periods_res, log) -> dict:
    out = {}
    dmax = max(cfg["delays"])
    for controller in ("c29", "c43"):
        names = workable(periods_res[controller])
        if not names:
            out[controller] = dict(variants=[], note="no variant converges at 1 kHz")
            continue
        var = variants(controller)
        base = mrmjax.sampling(4, controller, 1e-3, delay=dmax)
        members, labels = [], []
        for v in names:
            for d in cfg["delays"]:
                p, s = var[v]
                members.append((p.replace(sampling=base.replace(delay=jnp.full((4, 4), d, jnp.int32))), s))
                labels.append((v, d))
        sol, wall = _run_batch(_stack([m[0] for m in members]), _stack([m[1] for m in members]), cfg["horizon"], SAVE)
        res = {v: {} for v in names}
        for b, (v, d) in enumerate(labels):
            res[v][str(d)] = summarise(sol, b, cfg["times"], cfg["horizon"], "tau_max" in v)
        out[controller] = dict(variants=names, delays=list(cfg["delays"]), runs=res, wall_s=wall)
        log(f"{controller} delay ({wall:.1f} s): " + "; ".join(
            f"{v}: " + " ".join(f"{d}:{r['status'][0]}" for d, r in res[v].items()) for v in names))
    return out


def delay_map(cfg, log) -> dict:
    """Late RMS error against control period and one-way delay (in time: the
    delay in samples is ``round(d / T_s)``), for :data:`MAP_VARIANT`."""
    out = {}
    periods = [T for T in cfg["periods"] if T >= 1e-4]
    for controller in ("c29", "c43"):
        p, s = variants(controller)[MAP_VARIANT]
        res = {}
        for period in periods:
            ks = [round(d * 1e-3 / period) for d in cfg["map_delays_ms"]]
            base = mrmjax.sampling(4, controller, period, substeps=_substeps(period), delay=max(ks))
            members = [p.replace(sampling=base.replace(delay=jnp.full((4, 4), k, jnp.int32))) for k in ks]
            sol, wall = _run_batch(_stack(members), _stack([s] * len(ks)), cfg["horizon"], SAVE)
            res[f"{period:g}"] = {str(d): summarise(sol, b, cfg["times"], cfg["horizon"], False) | dict(samples=k)
                                  for b, (d, k) in enumerate(zip(cfg["map_delays_ms"], ks))}
            log(f"{controller} delay map T_s={period:g} ({wall:.1f} s): " + " ".join(
                f"{d}ms:{r['status'][0]}" for d, r in res[f"{period:g}"].items()))
        out[controller] = dict(variant=MAP_VARIANT, delays_ms=list(cfg["map_delays_ms"]), runs=res)
    return out


def _conditions(controller: str) -> dict:
    """name -> sampling keywords (every condition has the same keys: one program)."""
    enc12, enc16, none = 2 * math.pi / 4096, 2 * math.pi / 65536, 1e-9
    task = lambda x, dx: dict(noise_X=x, noise_dX=dx) if controller == "c29" else dict(noise_X=x)
    quiet = dict(noise_q=0.0, noise_dq=0.0, **task(0.0, 0.0))
    return {
        "encoder 12 bit, dq noise 1e-2": dict(quantization_q=enc12, noise_q=0.0, noise_dq=1e-2, **task(1e-4, 1e-3),
                                              loss=0.0),
        "encoder 16 bit, dq noise 1e-3": dict(quantization_q=enc16, noise_q=0.0, noise_dq=1e-3, **task(1e-4, 1e-3),
                                              loss=0.0),
        "loss 1 %": dict(quantization_q=none, **quiet, loss=0.01),
        "loss 5 %": dict(quantization_q=none, **quiet, loss=0.05),
        "loss 10 %": dict(quantization_q=none, **quiet, loss=0.10),
        "encoder 12 bit + loss 10 %": dict(quantization_q=enc12, noise_q=0.0, noise_dq=1e-2, **task(1e-4, 1e-3),
                                           loss=0.10),
    }


def noise_loss(cfg, periods_res, log) -> dict:
    out = {}
    for controller in ("c29", "c43"):
        names = workable(periods_res[controller], k=3)
        if not names:
            out[controller] = dict(variants=[], note="no variant converges at 1 kHz")
            continue
        var, conds = variants(controller), _conditions(controller)
        members, labels = [], []
        for v in names:
            for c, kw in conds.items():
                for seed in range(cfg["seeds"]):
                    p, s = var[v]
                    members.append((p.replace(sampling=mrmjax.sampling(4, controller, 1e-3, seed=seed, **kw)), s))
                    labels.append((v, c, seed))
        sol, wall = _run_batch(_stack([m[0] for m in members]), _stack([m[1] for m in members]), cfg["horizon"], SAVE)
        res = {v: {c: [] for c in conds} for v in names}
        for b, (v, c, seed) in enumerate(labels):
            res[v][c].append(summarise(sol, b, cfg["times"], cfg["horizon"], "tau_max" in v) | dict(seed=seed))
        clean = {v: periods_res[controller]["sampled"]["0.001"][v] for v in names}
        out[controller] = dict(variants=names, conditions=conds, runs=res, clean=clean, wall_s=wall)
        log(f"{controller} noise/loss ({wall:.1f} s): " + "; ".join(
            f"{v}/{c}: " + ",".join(f"{r['err_rms_late']:.3g}" if r["err_rms_late"] is not None else "div" for r in rs)
            for v in names for c, rs in res[v].items()))
    return out


# -- figures -----------------------------------------------------------------------------
def _save(fig, out: pathlib.Path, name: str) -> str:
    """Lay out, write ``out/name`` and close ``fig``; returns ``name``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def figures(res: dict, out: pathlib.Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _color = lambda i: plt.cm.tab20((2 * i) % 20 + (2 * i) // 20)

    written = []
    pm = res["period"]
    periods = [float(k) for k in next(iter(pm.values()))["sampled"]]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9), sharex=True)
    for row, (controller, r) in enumerate(pm.items()):
        ax_e, ax_t = axes[row]
        for i, v in enumerate(r["variants"]):
            color = _color(i)
            e = [r["sampled"][f"{T:g}"][v]["err_rms_late"] for T in periods]
            tq = [r["sampled"][f"{T:g}"][v]["peak_torque"] for T in periods]
            ok = [x is not None for x in e]
            ax_e.plot([T for T, o in zip(periods, ok) if o], [x for x in e if x is not None], "o-", color=color,
                      label=v)
            bad = [T for T, o in zip(periods, ok) if not o]
            ax_e.plot(bad, [10.0 * 1.25 ** i] * len(bad), "x", color=color, ms=8, mew=2)
            tq_ok = [(T, x) for T, x, o in zip(periods, tq, ok) if o]
            ax_t.plot([T for T, _ in tq_ok], [x for _, x in tq_ok], "o-", color=color, label=v)
            c = r["continuous"][v]
            if c["err_rms_late"] is not None:
                ax_e.axhline(c["err_rms_late"], color=color, ls=":", lw=0.8)
        ax_e.axhline(TRACKS, color="k", lw=0.8)
        ax_e.set(xscale="log", yscale="log", ylabel=f"late RMS tracking error (m), {SCENARIO[controller]} ({controller})",
                 title=f"{SCENARIO[controller]}: RMS error, last 20 % of {res['config']['horizon']:g} s (x: diverged; "
                       "dotted: continuous)")
        ax_t.set(xscale="log", yscale="log", ylabel="peak commanded |τ| (N·m)",
                 title=f"{SCENARIO[controller]}: peak commanded torque, runs that did not diverge")
        ax_e.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("control period T_s (s)")
    written.append(_save(fig, out, "period.png"))

    fig, axes = plt.subplots(1, 2, figsize=(14, 5.5))
    for ax, (controller, r) in zip(axes, pm.items()):
        cols = ["cont."] + [f"{T:g}" for T in periods]
        grid = np.full((len(r["variants"]), len(cols)), np.nan)
        for i, v in enumerate(r["variants"]):
            for j, T in enumerate(cols):
                rr = r["continuous"][v] if j == 0 else r["sampled"][T][v]
                grid[i, j] = np.log10(rr["err_rms_late"]) if rr["err_rms_late"] is not None else np.nan
        im = ax.imshow(grid, cmap="viridis_r", vmin=-4, vmax=1, aspect="auto")
        for i, v in enumerate(r["variants"]):
            for j, T in enumerate(cols):
                rr = r["continuous"][v] if j == 0 else r["sampled"][T][v]
                txt = "div" if rr["status"] == "diverged" else f"{rr['err_rms_late']:.0e}"
                ax.text(j, i, txt, ha="center", va="center", fontsize=6,
                        color="red" if rr["status"] == "diverged" else "w")
        ax.set_xticks(range(len(cols)), cols, rotation=45, fontsize=7)
        ax.set_yticks(range(len(r["variants"])), r["variants"], fontsize=7)
        ax.set(xlabel="control period T_s (s)", title=f"{SCENARIO[controller]} ({controller}): log10 late RMS error (m)")
        fig.colorbar(im, ax=ax, shrink=0.8)
    written.append(_save(fig, out, "map.png"))

    series = out / "series.npz"
    if series.exists():
        ser = np.load(series)
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
        for ax, (controller, r) in zip(axes, pm.items()):
            cont = ser[f"{controller}|continuous"]
            khz = ser[f"{controller}|0.001"] if f"{controller}|0.001" in ser.files else None
            ts = np.arange(cont.shape[1]) * SAVE * 10
            for i, v in enumerate(r["variants"]):
                ok = khz is not None and r["sampled"]["0.001"][v]["status"] != "diverged"
                if not ok and v != "paper":
                    continue
                ax.plot(ts, cont[i], ":", color=_color(i), lw=1)
                if ok:
                    ax.plot(ts, khz[i], "-", color=_color(i), lw=1, label=f"{v} ({r['sampled']['0.001'][v]['status']})")
                else:
                    ax.plot([], [], ":", color=_color(i), label=f"{v} (continuous only: 1 kHz diverges)")
            ax.set(yscale="log", xlabel="t (s)", ylabel="max_i |X_i - X0| (m)",
                   title=f"{SCENARIO[controller]}: 1 kHz (solid) vs continuous (dotted), runs not diverged at 1 kHz")
            ax.legend(fontsize=6)
        written.append(_save(fig, out, "timeseries_1khz.png"))

    dl = res.get("delay", {})
    if any(d.get("variants") for d in dl.values()):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for ax, (controller, d) in zip(axes, dl.items()):
            for i, v in enumerate(d.get("variants", [])):
                ds = d["delays"]
                e = [d["runs"][v][str(k)]["err_rms_late"] for k in ds]
                ax.plot([k for k, x in zip(ds, e) if x is not None], [x for x in e if x is not None], "o-",
                        color=f"C{i}", label=v)
                ax.plot([k for k, x in zip(ds, e) if x is None], [10.0 * 1.25 ** i] * sum(x is None for x in e), "x",
                        color=f"C{i}", ms=9, mew=2)
            ax.axhline(TRACKS, color="k", lw=0.8)
            ax.set(yscale="log", xlabel="one-way delay on every edge (samples of 1 ms)",
                   ylabel="late RMS tracking error (m)", title=f"{SCENARIO[controller]} at 1 kHz (x: diverged)")
            ax.legend(fontsize=7)
        written.append(_save(fig, out, "delay.png"))

    dm = res.get("delay_map", {})
    if dm:
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
        for ax, (controller, d) in zip(axes, dm.items()):
            ps, ds = list(d["runs"]), d["delays_ms"]
            grid = np.full((len(ds), len(ps)), np.nan)
            for j, T in enumerate(ps):
                for i, dd in enumerate(ds):
                    rr = d["runs"][T][str(dd)]
                    grid[i, j] = np.log10(rr["err_rms_late"]) if rr["err_rms_late"] is not None else np.nan
                    ax.text(j, i, "div" if rr["status"] == "diverged" else f"{rr['err_rms_late']:.2g}", ha="center",
                            va="center", fontsize=7, color="red" if rr["status"] == "diverged" else "w")
            im = ax.imshow(grid, cmap="viridis_r", vmin=-2, vmax=0.5, aspect="auto", origin="lower")
            ax.set_xticks(range(len(ps)), ps, fontsize=7)
            ax.set_yticks(range(len(ds)), ds, fontsize=7)
            ax.set(xlabel="control period T_s (s)", ylabel="one-way delay, every edge (ms)",
                   title=f"{SCENARIO[controller]}, {d['variant']}: log10 late RMS error (m)")
            fig.colorbar(im, ax=ax, shrink=0.8)
        written.append(_save(fig, out, "delay_map.png"))

    nl = res.get("noise", {})
    if any(d.get("variants") for d in nl.values()):
        fig, axes = plt.subplots(1, 2, figsize=(13, 5))
        for ax, (controller, d) in zip(axes, nl.items()):
            conds = list(d.get("conditions", {}))
            for i, v in enumerate(d.get("variants", [])):
                xs = np.arange(len(conds) + 1) + 0.3 * i
                vals = [[d["clean"][v]["err_rms_late"]]] + [[r["err_rms_late"] for r in d["runs"][v][c]] for c in conds]
                for x, vs in zip(xs, vals):
                    ys = [y if y is not None else 10.0 for y in vs]
                    ax.plot([x] * len(ys), ys, "o" if None not in vs else "x", color=f"C{i}",
                            label=v if x == xs[0] else None)
            ax.set_xticks(np.arange(len(conds) + 1), ["clean"] + conds, rotation=30, ha="right", fontsize=7)
            ax.axhline(TRACKS, color="k", lw=0.8)
            ax.set(yscale="log", ylabel="late RMS tracking error (m)", title=f"{SCENARIO[controller]} at 1 kHz, per seed")
            ax.legend(fontsize=7)
        written.append(_save(fig, out, "noise_loss.png"))
    return written


def summary(res: dict) -> str:
    """Markdown tables of the measured numbers (``summary.md``)."""
    cfg = res["config"]
    lines = [f"Measured by `python experiments/implementation/run.py{' --quick' if cfg['quick'] else ''}`: horizon "
             f"{cfg['horizon']:g} s, wall {res.get('wall_s', float('nan')):.0f} s, load average "
             f"{cfg['load_at_start']} at the start, {cfg['load_at_end']} at the end ({cfg['cpu_count']} CPUs).", ""]
    if "onset" in res:
        lines += ["Simulation 2 from Table 1, first 20 ms: time at which max |q| first exceeds 1e3 rad.", "",
                  "| T_s (s) | |q| > 1e3 at (s) | saves every (s) |", "| --- | --- | --- |"]
        lines += [f"| {T} | {o['t_left_q_1e3'] if o['t_left_q_1e3'] is not None else 'not within 20 ms'} | "
                  f"{o['save_every']:g} |" for T, o in res["onset"].items()]
        lines.append("")
    for controller, r in res["period"].items():
        periods = list(r["sampled"])
        lines += [f"### {SCENARIO[controller]} (controller {controller[1:]}): late RMS error (m), status per period",
                  "", "Cell: late RMS error (last 20 % of the horizon) or `div@t` (diverged at t s); "
                  "t = tracks, b = bounded, not tracking.", "",
                  "| variant | continuous | " + " | ".join(periods) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in periods) + " |"]
        cell = lambda x: (f"div@{x['t_diverged']:.3g}" if x["status"] == "diverged"
                          else f"{x['err_rms_late']:.3g} {x['status'][0]}")
        for v in r["variants"]:
            lines.append(f"| {v} | {cell(r['continuous'][v])} | " +
                         " | ".join(cell(r["sampled"][T][v]) for T in periods) + " |")
        lines += ["", f"{SCENARIO[controller]}: peak commanded |τ| (N·m) over the run (Health.peak_torque, "
                  "max over agents); after 0.5 s in brackets (from the 1 ms saves).", "",
                  "| variant | continuous | " + " | ".join(periods) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in periods) + " |"]
        tq = lambda x: ("div" if x["status"] == "diverged" else
                        f"{x['peak_torque']:.2g} ({x['peak_torque_late']:.2g})")
        for v in r["variants"]:
            lines.append(f"| {v} | {tq(r['continuous'][v])} | " + " | ".join(tq(r["sampled"][T][v]) for T in periods)
                         + " |")
        lines.append("")
    for controller, d in res.get("delay", {}).items():
        if not d.get("variants"):
            lines += [f"Delay, {SCENARIO[controller]}: {d.get('note')}", ""]
            continue
        lines += [f"### {SCENARIO[controller]} at 1 kHz: late RMS error (m) against one-way delay (samples, every edge)",
                  "", "| variant | " + " | ".join(map(str, d["delays"])) + " |",
                  "| --- | " + " | ".join("---" for _ in d["delays"]) + " |"]
        for v in d["variants"]:
            lines.append(f"| {v} | " + " | ".join(
                (f"div@{x['t_diverged']:.3g}" if x["status"] == "diverged" else f"{x['err_rms_late']:.3g}")
                for x in (d["runs"][v][str(k)] for k in d["delays"])) + " |")
        lines.append("")
    for controller, d in res.get("delay_map", {}).items():
        ps = list(d["runs"])
        lines += [f"### {SCENARIO[controller]}, {d['variant']}: late RMS error (m), one-way delay (ms) x period", "",
                  "| delay (ms) | " + " | ".join(ps) + " |", "| --- | " + " | ".join("---" for _ in ps) + " |"]
        for dd in d["delays_ms"]:
            lines.append(f"| {dd} | " + " | ".join(
                (f"div@{x['t_diverged']:.3g}" if x["status"] == "diverged" else f"{x['err_rms_late']:.3g}")
                for x in (d["runs"][T][str(dd)] for T in ps)) + " |")
        lines.append("")
    for controller, d in res.get("noise", {}).items():
        if not d.get("variants"):
            lines += [f"Noise and loss, {SCENARIO[controller]}: {d.get('note')}", ""]
            continue
        conds = list(d["conditions"])
        lines += [f"### {SCENARIO[controller]} at 1 kHz: late RMS error (m), sensors and packet loss "
                  f"(per seed, {cfg['seeds']} seeds)", "",
                  "| variant | clean | " + " | ".join(conds) + " |", "| --- | --- | " + " | ".join("---" for _ in conds) + " |"]
        for v in d["variants"]:
            fmt = lambda x: "div" if x["err_rms_late"] is None else f"{x['err_rms_late']:.4g}"
            lines.append(f"| {v} | {fmt(d['clean'][v])} | " + " | ".join(
                ", ".join(fmt(x) for x in d["runs"][v][c]) for c in conds) + " |")
        lines.append("")
    if "tuned" in res:
        lines += ["### Controller (29) tuned for 1 kHz with noise (tuned_1khz/)", "", res["tuned"]["table"], ""]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer periods, 2 s horizon (a few minutes)")
    ap.add_argument("--out", type=pathlib.Path, default=None)
    ap.add_argument("--replot", action="store_true", help="redraw the figures from OUT/results.json")
    ap.add_argument("--parts", nargs="+", default=["onset", "period", "delay", "noise", "delay_map", "tuned"])
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    out = args.out or HERE / ("results_quick" if args.quick else "results")
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        res = json.loads((out / "results.json").read_text())
        res["figures"] = figures(res, out)
        (out / "results.json").write_text(json.dumps(res, indent=1, default=float))
        (out / "summary.md").write_text(summary(res))
        return
    t_start = time.perf_counter()
    log = lambda msg: print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)
    load = " ".join(pathlib.Path("/proc/loadavg").read_text().split()[:3]) if pathlib.Path("/proc/loadavg").exists() else "?"
    res = dict(config=dict(cfg, quick=args.quick, tracks_below_m=TRACKS, late_fraction=LATE, diverged_q_above=DIVERGED_Q,
                           save_every=SAVE, plant_substep_max=PLANT_H, load_at_start=load,
                           cpu_count=os.cpu_count(), jax=jax.__version__))
    if "onset" in args.parts:
        res["onset"] = onset(log)
    res["period"] = period_map(cfg, log)
    if "delay" in args.parts:
        res["delay"] = delay_sweep(cfg, res["period"], log)
    if "noise" in args.parts:
        res["noise"] = noise_loss(cfg, res["period"], log)
    if "delay_map" in args.parts:
        res["delay_map"] = delay_map(cfg, log)
    if "tuned" in args.parts:
        import tuned_gains  # beside this script

        log("tuned: mrmjax tune for 1 kHz with noise, then the three gain sets on one held-out set")
        res["tuned"] = tuned_gains.compare(out / "tuned_1khz", quick=args.quick)
    res["wall_s"] = time.perf_counter() - t_start
    res["config"]["load_at_end"] = " ".join(pathlib.Path("/proc/loadavg").read_text().split()[:3]) \
        if pathlib.Path("/proc/loadavg").exists() else "?"
    (out / "results.json").write_text(json.dumps(res, indent=1, default=float))
    np.savez_compressed(out / "series.npz", **SERIES)
    res["figures"] = figures(res, out)
    (out / "results.json").write_text(json.dumps(res, indent=1, default=float))
    (out / "summary.md").write_text(summary(res))
    log(f"done: {out}/results.json, {', '.join(res['figures'])}; wall {res['wall_s']:.0f} s (before figures)")


if __name__ == "__main__":
    main()
