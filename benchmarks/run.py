"""The full benchmark suite (``make bench``): writes
``benchmarks/results.json``, ``benchmarks/RESULTS.md`` and plots under
``benchmarks/``.

    PYTHONPATH=. python benchmarks/run.py                 # everything (~30 min on 2 cores)
    PYTHONPATH=. python benchmarks/run.py --small         # reduced grids, for checking the script
    PYTHONPATH=. python benchmarks/run.py --only throughput,gradient
    PYTHONPATH=. python benchmarks/run.py --markdown-only # RESULTS.md again from results.json

Sections:

* ``throughput``: agent-steps/s of the fixed-step RK4 rollout, both controllers,
  float32 and float64, against batch size (N = 4) and team size N.
* ``flops``: XLA's flops per agent-step, the achieved rate, and this CPU's
  measured matmul rate and nominal peak.
* ``accuracy``: time to 1e-4 and 1e-6 m in X on Simulation 2 from t = 1 s to
  3 s against a DOP853 reference, one scenario and a batch of 1,024; the peers
  (SciPy RK45 loop, vectorised NumPy RK4, mrmjax's adaptive path) as ratios;
  how far SciPy gets through the full scenario in a fixed budget.
* ``gradient``: reverse-mode gradient of a tuning cost over the forward cost,
  compile times and XLA's memory figures, against the horizon, with and
  without checkpointing.
* ``hot_path``: the profile and the prototype variants of
  ``profile_hot_path.py``.

Timings exclude compilation (reported apart), call ``block_until_ready`` and
are medians of repeats; peers are timed in the same run.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import _measure  # noqa: E402
import profile_hot_path  # noqa: E402
from _common import HERE, compile_fn, devices_for, machine, time_call, use_every_core, write_json  # noqa: E402

SECTIONS = ("throughput", "flops", "accuracy", "gradient", "hot_path")
DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def section_throughput(small: bool) -> dict:
    batches = (1, 64, 1024) if small else (1, 16, 256, 1024, 4096, 16384)
    teams = (4, 16) if small else (4, 16, 64, 256)
    total_agents = 1024 if small else 16384  # team sweep at a fixed number of agents: batch = total / N
    out = dict(vs_batch=[], vs_n=[], whole_cpu=[])
    if len(jax.devices()) > 1:  # the headline work with the batch sharded over one CPU device per core
        for dname, dtype in DTYPES.items():
            for b in ((1024,) if small else (4096, 16384)):
                n_dev = devices_for(b)
                r = _measure.throughput("c29", 4, b, dtype, steps=100, repeats=3, devices=n_dev)
                out["whole_cpu"].append(r)
                _log(f"throughput c29 {dname} N=4 B={b} on {n_dev} devices: {r['agent_steps_per_s']:.3g}")
    for controller in ("c29", "c43"):
        for dname, dtype in DTYPES.items():
            for b in batches:
                r = _measure.throughput(controller, 4, b, dtype, steps=100, repeats=3)
                out["vs_batch"].append(r)
                _log(f"throughput {controller} {dname} N=4 B={b}: {r['agent_steps_per_s']:.3g}")
            for n in teams:
                r = _measure.throughput(controller, n, max(1, total_agents // n), dtype, steps=100, repeats=3)
                out["vs_n"].append(r)
                _log(f"throughput {controller} {dname} N={n} B={r['batch']}: {r['agent_steps_per_s']:.3g}")
    return out


def _peak() -> dict:
    """This CPU's measured dense matmul rate (XLA, both cores) and the nominal
    AVX-512 FMA peak from the reported clock (2 FMA units assumed)."""
    out = {}
    for dname, dtype in DTYPES.items():
        n = 2048
        a = jnp.ones((n, n), dtype)
        c, _ = compile_fn(lambda x: x @ x, a)
        t = time_call(c, a, repeats=5)
        out[f"matmul_gflops_{dname}"] = 2 * n**3 / t["median"] / 1e9
    mhz = None
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz"):
                mhz = float(line.split(":")[1])
                break
    except OSError:
        pass
    import os

    cores = os.cpu_count() or 1
    if mhz:
        out["clock_mhz_reported"] = mhz
        out["nominal_peak_gflops_float32"] = cores * mhz / 1e3 * 2 * 2 * 16
        out["nominal_peak_gflops_float64"] = cores * mhz / 1e3 * 2 * 2 * 8
    out["cores"] = cores
    return out


def section_flops(thr: dict | None, small: bool) -> dict:
    out = dict(peak=_peak(), per_step=[])
    for controller in ("c29", "c43"):
        for dname, dtype in DTYPES.items():
            r = _measure.step_flops(controller, 4, 1024, dtype)
            rate = None
            if thr:
                big = [x for x in thr["vs_batch"] if x["controller"] == controller and x["dtype"] == dname]
                if big:
                    best = max(big, key=lambda x: x["batch"])
                    rate = best["agent_steps_per_s"]
                    r["rollout_batch"] = best["batch"]
            r["rollout_agent_steps_per_s"] = rate
            if rate and r["flops_per_agent_step"]:
                r["achieved_gflops"] = r["flops_per_agent_step"] * rate / 1e9
                r["fraction_of_matmul_rate"] = r["achieved_gflops"] / out["peak"][f"matmul_gflops_{dname}"]
                nom = out["peak"].get(f"nominal_peak_gflops_{dname}")
                r["fraction_of_nominal_peak"] = r["achieved_gflops"] / nom if nom else None
            out["per_step"].append(r)
            _log(f"flops {controller} {dname}: {r['flops_per_agent_step']}")
    return out


def section_accuracy(small: bool) -> dict:
    out = {}
    # One scenario, 1e-4.
    out["tol_1e-4_batch_1"] = _measure.scipy_comparison(batch=1, n_check=1, repeats=3)
    _log(f"accuracy 1e-4 B=1: speedup {out['tol_1e-4_batch_1'].get('scipy_speedup')}")
    # Peers at a moderate batch: SciPy loop, NumPy RK4 over the batch, adaptive.
    pb = 32 if small else 64
    out["peers"] = _measure.scipy_comparison(batch=pb, n_check=3, repeats=2, numpy_batch=pb, adaptive=True)
    _log(f"accuracy peers B={pb}: speedup {out['peers'].get('scipy_speedup')}")
    # A batch of 1,024 (SciPy's loop is linear in scenarios: its figure is per scenario).
    big = 128 if small else 1024
    out[f"tol_1e-4_batch_{big}"] = _measure.scipy_comparison(batch=big, n_check=3, repeats=1,
                                                              dtypes=(jnp.float32, jnp.float64), devices=devices_for(big))
    _log(f"accuracy 1e-4 B={big}: speedup {out[f'tol_1e-4_batch_{big}'].get('scipy_speedup')}")
    # 1e-6: the fixed-step path is first order through sgn; one scenario.
    out["tol_1e-6_batch_1"] = _measure.scipy_comparison(
        batch=1, n_check=1, tol=1e-6, repeats=1, ref_rtol=1e-12,
        dts=(6.25e-6, 3.125e-6, 1.5625e-6) if not small else (6.25e-6,), located_dts=(1e-3, 5e-4, 2.5e-4, 1.25e-4),
        rtols=(1e-8, 5e-9, 2e-9, 1e-9, 1e-10))
    _log(f"accuracy 1e-6 B=1: speedup {out['tol_1e-6_batch_1'].get('scipy_speedup')}")
    out["scipy_full_scenario"] = _measure.scipy_full_budget(budget_s=20.0 if small else 60.0)
    _log(f"scipy full scenario: reached t = {out['scipy_full_scenario']['t_reached']:.3f} s")
    return out


def section_gradient(small: bool) -> dict:
    horizons = (0.25, 0.5) if small else (0.25, 0.5, 1.0, 2.0)
    out = []
    for checkpoint in (False, True):
        for h in horizons:
            r = _measure.gradient_cost(horizon=h, batch=16, dtype=jnp.float64, checkpoint=checkpoint, repeats=3)
            out.append(r)
            _log(f"gradient h={h} ckpt={checkpoint}: ratio {r['grad_over_forward']:.2f}, "
                 f"compile {r['compile_s_forward']:.1f}/{r['compile_s_grad']:.1f} s")
    return dict(vs_horizon=out)


def section_hot_path(small: bool) -> dict:
    b = 1024 if small else 4096
    out = dict(hlo_rk4_step=profile_hot_path.hlo_rk4_step(b, jnp.float32), stages=profile_hot_path.stages(b, jnp.float32))
    for dname, dtype in DTYPES.items():
        out[f"variants_{dname}"] = profile_hot_path.variants(b, dtype)
        _log(f"hot path variants {dname} done")
    out["gradient_prototype"] = profile_hot_path.gradient_variant()
    out["gradient_checkpointing"] = profile_hot_path.gradient_checkpointing()
    return out


# -- report ----------------------------------------------------------------------------------
def _fmt(x, spec=".3g"):
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def _table(headers, rows) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def plots(res: dict, where: pathlib.Path = HERE) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    made = []
    thr = res.get("throughput")
    if thr:
        for key, axis, fname in (("vs_batch", "batch", "throughput_batch.png"), ("vs_n", "n_agents", "throughput_n.png")):
            fig, ax = plt.subplots(figsize=(6, 4))
            for c in ("c29", "c43"):
                for d in DTYPES:
                    pts = sorted((r[axis], r["agent_steps_per_s"]) for r in thr[key] if r["controller"] == c and r["dtype"] == d)
                    if pts:
                        ax.loglog(*zip(*pts), "o-", label=f"{c} {d}")
            ax.axhline(1e7, color="grey", ls="--", lw=0.8, label="target 1e7")
            ax.set_xlabel("batch size" if axis == "batch" else "team size N")
            ax.set_ylabel("agent-steps / s")
            ax.legend(fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
            fig.tight_layout()
            fig.savefig(where / fname, dpi=110)
            plt.close(fig)
            made.append(fname)
    grad = res.get("gradient")
    if grad:
        fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
        for ck in (False, True):
            pts = sorted((r["horizon"], r["grad_over_forward"], r["compile_s_grad"], r["compile_s_forward"])
                         for r in grad["vs_horizon"] if r["checkpoint"] == ck)
            if pts:
                h, ratio, cg, cf_ = zip(*pts)
                axs[0].plot(h, ratio, "o-", label=f"checkpoint={ck}")
                axs[1].plot(h, cg, "o-", label=f"grad, checkpoint={ck}")
                axs[1].plot(h, cf_, "s--", label=f"forward, checkpoint={ck}")
        axs[0].set_xlabel("horizon (s)"), axs[0].set_ylabel("gradient / forward time"), axs[0].legend(fontsize=8)
        axs[1].set_xlabel("horizon (s)"), axs[1].set_ylabel("compile time (s)"), axs[1].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(where / "gradient_horizon.png", dpi=110)
        plt.close(fig)
        made.append("gradient_horizon.png")
    return made


def markdown(res: dict) -> str:
    m = res["machine"]
    md = ["# mrmjax benchmark results\n",
          f"Generated by `benchmarks/run.py` on {m['time_utc']}: {m['cpu']} ({m['cores']} cores), "
          f"device kind `{m['device_kind']}` ({m['backend']}), JAX {m['jax']}, NumPy {m['numpy']}, "
          f"mrmjax {m['mrmjax']}. Timings exclude compilation (reported apart), call `block_until_ready` "
          "and are medians of repeats (spread = min–max of the repeats); peers are timed in the same run. "
          "The machine is shared: other processes' load shows in the spread.\n"]
    thr = res.get("throughput")
    if thr:
        md.append("## Throughput (fixed-step RK4, after the stiff phase)\n")
        md.append("Simulation 2 (c29, RK4 1e-3 s) and Simulation 3 (c43, RK4 5e-4 s) teams from their state after the "
                  "stiff start, perturbed per batch member; 100 steps; tracking error recorded every 100 steps. "
                  "Agent-steps/s = batch × N × steps / seconds. Target: 1e7 (float32, c29, batch ≥ 4096).\n")
        rows = [(r["controller"], r["dtype"], r["n_agents"], r["batch"], r["agent_steps_per_s"],
                 f"{_fmt(r['agent_steps_per_s_spread']['min'])}–{_fmt(r['agent_steps_per_s_spread']['max'])}",
                 r["compile_s"], r["all_finite"]) for r in thr["vs_batch"] + thr["vs_n"]]
        md.append(_table(["controller", "dtype", "N", "batch", "agent-steps/s", "spread", "compile s", "finite"], rows))
        md.append("Rows after the batch sweep: team size N at a fixed total of agents (batch = total / N); the "
                  "consensus products are dense N×N, so cost per agent grows with N. Every row above runs on one "
                  "XLA CPU device, which uses one core.\n")
        if thr.get("whole_cpu"):
            md.append("The whole CPU: the batch sharded over one XLA CPU device per core (a one-axis `Mesh`, "
                      "parameters replicated):\n")
            rows = [(r["controller"], r["dtype"], r["n_agents"], r["batch"], r["devices"], r["agent_steps_per_s"],
                     f"{_fmt(r['agent_steps_per_s_spread']['min'])}–{_fmt(r['agent_steps_per_s_spread']['max'])}",
                     r["compile_s"], r["all_finite"]) for r in thr["whole_cpu"]]
            md.append(_table(["controller", "dtype", "N", "batch", "devices", "agent-steps/s", "spread", "compile s",
                              "finite"], rows))
        md.append("![throughput vs batch](throughput_batch.png) ![throughput vs N](throughput_n.png)\n")
    fl = res.get("flops")
    if fl:
        pk = fl["peak"]
        md.append("## Distance from the machine's limit\n")
        md.append(f"Measured XLA matmul (2048²): {_fmt(pk.get('matmul_gflops_float32'))} GFLOP/s float32, "
                  f"{_fmt(pk.get('matmul_gflops_float64'))} GFLOP/s float64. Nominal AVX-512 FMA peak at the reported "
                  f"{_fmt(pk.get('clock_mhz_reported'))} MHz: {_fmt(pk.get('nominal_peak_gflops_float32'))} / "
                  f"{_fmt(pk.get('nominal_peak_gflops_float64'))} GFLOP/s. Flops per agent-step from XLA's cost "
                  "analysis of one RK4 step as `rollout_batch` takes it (c29: the hot path on (N, B) columns; c43: "
                  "vmap of the generic pipeline; transcendentals are not counted as flops by XLA).\n")
        rows = [(r["controller"], r["dtype"], r["flops_per_agent_step"], r.get("rollout_agent_steps_per_s"),
                 r.get("achieved_gflops"), r.get("fraction_of_matmul_rate"), r.get("fraction_of_nominal_peak"))
                for r in fl["per_step"]]
        md.append(_table(["controller", "dtype", "flops / agent-step", "agent-steps/s (largest batch)",
                          "achieved GFLOP/s", "of matmul rate", "of nominal peak"], rows))
    acc = res.get("accuracy")
    if acc:
        md.append("## Time to accuracy and peers (Simulation 2, t = 1 s → 3 s)\n")
        md.append("Every solver's X, sampled every 0.05 s, must be within the tolerance of a SciPy DOP853 reference "
                  "(rtol 1e-10, or 1e-12 for the 1e-6 rows) on the checked scenarios. mrmjax, two fixed-step "
                  "integrators, each at the largest step of its grid that meets it (float64; float32 first in the "
                  "large-batch row), one device: plain RK4 (`rk4`) and RK4 that locates the observer's sign switches "
                  "(`rk4_located`, `RK4(locate_switches=True)`). SciPy RK45 (`atol = rtol·1e-3`): the loosest rtol "
                  "that meets it, one scenario at a time. Both grids step by factors ≤ 2.5. Ratios are per-scenario "
                  "times. The window stops at 3 s because past ≈ 3.5 s the observer approaches sliding (switches "
                  "cluster; spec section 7) and fixed-step runs at 5e-5 and 1e-4 s already differ by more than 1e-3 m.\n")
        rows = []
        for key, r in acc.items():
            if not key.startswith("tol_") and key != "peers":
                continue
            sp = r.get("scipy")
            for method, mj in (r.get("mrmjax_by_method") or {"-": None}).items():
                rows.append((key, r["batch"], r["tol"], method, mj and mj["dt"], mj and mj["dtype"], mj and mj["err"],
                             mj and mj["per_scenario_s"], mj and mj["compile_s"], sp and sp["rtol"], sp and sp["err"],
                             sp and sp["per_scenario_s"], (r.get("scipy_speedup_by_method") or {}).get(method)))
        md.append(_table(["run", "batch", "tol (m)", "mrmjax integrator", "dt", "dtype", "mrmjax err", "mrmjax s/scenario",
                          "compile s", "SciPy rtol", "SciPy err", "SciPy s/scenario", "SciPy / mrmjax"], rows))
        for key, r in acc.items():
            wc = r.get("mrmjax_whole_cpu") if isinstance(r, dict) else None
            if wc:
                md.append(f"`{key}` ({wc.get('method', 'rk4')}) with the batch split over {wc['devices']} CPU devices "
                          f"(the whole CPU, one program per device): {_fmt(wc['per_scenario_s'])} s per scenario, "
                          f"{_fmt(r['scipy_speedup_whole_cpu'])}× SciPy's loop (which uses one core).\n")
        pe = acc.get("peers", {})
        prow = []
        if "numpy_rk4" in pe:
            n = pe["numpy_rk4"]
            prow.append(("NumPy RK4 vectorised over the batch", n["batch"], n["dt"], n["err"], n["per_scenario_s"],
                         n.get("ratio_to_mrmjax_rk4", n["ratio_to_mrmjax"])))
        ad = (pe.get("adaptive") or {}).get("chosen")
        if ad:
            prow.append((f"mrmjax Adaptive (h_max {ad['h_max']:g})", pe["batch"], None, ad["err"], ad["per_scenario_s"],
                         ad.get("ratio_to_mrmjax_rk4")))
        lo = (pe.get("mrmjax_by_method") or {}).get("rk4_located")
        if lo and "rk4" in pe.get("mrmjax_by_method", {}):
            prow.append((f"mrmjax RK4, switches located (dt {lo['dt']:g})", pe["batch"], lo["dt"], lo["err"],
                         lo["per_scenario_s"], lo["per_scenario_s"] / pe["mrmjax_by_method"]["rk4"]["per_scenario_s"]))
        if "scipy" in pe:
            prow.append((f"SciPy RK45 loop (rtol {pe['scipy']['rtol']:g})", 1, None, pe["scipy"]["err"],
                         pe["scipy"]["per_scenario_s"], (pe.get("scipy_speedup_by_method") or {}).get("rk4")))
        if prow:
            md.append("Peers on the same work (batch of the `peers` row), as time per scenario over mrmjax's plain "
                      "RK4 (NumPy RK4 runs at that step):\n")
            md.append(_table(["peer", "batch", "dt", "err (m)", "s / scenario", "ratio to mrmjax RK4"], prow))
        if pe.get("adaptive") and not ad:
            md.append("mrmjax Adaptive did not meet the tolerance at any h_max tried: "
                      + ", ".join(f"h_max {t['h_max']:g} → {t['err']:.2g} m" for t in pe["adaptive"]["tried"]) + "\n")
        for key, r in acc.items():
            for method in ("rk4", "rk4_located"):
                if key.startswith("tol_") and method not in (r.get("mrmjax_by_method") or {}):
                    md.append(f"`{key}`: mrmjax {method} met no step tried: "
                              + ", ".join(f"dt {t['dt']:g} → {t['err']:.2g} m" for t in r["mrmjax_tried"]
                                          if t.get("method", "rk4") == method) + ".\n")
            if key.startswith("tol_") and "scipy" not in r:
                md.append(f"`{key}`: SciPy met no rtol tried: "
                          + ", ".join(f"rtol {t['rtol']:g} → {t['err']:.2g} m" for t in r["scipy_tried"]) + ".\n")
        fs = acc.get("scipy_full_scenario")
        if fs:
            md.append(f"\nSciPy RK45 (rtol {fs['rtol']:g}) on the full Simulation 2 from t = 0: reached "
                      f"t = {fs['t_reached']:.3f} s of {fs['horizon']:g} s in a {fs['budget_s']:g} s budget "
                      f"({fs['nfev']} evaluations).\n")
    gr = res.get("gradient")
    if gr:
        md.append("## Gradient cost and compile time against the horizon\n")
        md.append("Cost: mean squared tracking error (sampled every 0.05 s) over a batch of 16 perturbed Simulation 2 "
                  "teams, float64, RK4 1e-3 s; gradient with respect to all twelve gains by reverse mode. Memory: "
                  "XLA's temporary buffers of the compiled program. Targets: gradient ≤ 4× forward, gradient "
                  "compile ≤ 30 s and flat in the horizon.\n")
        rows = [(r["horizon"], r["steps"], r["checkpoint"], r["forward_s"]["median"], r["grad_s"]["median"],
                 r["grad_over_forward"], r["compile_s_forward"], r["compile_s_grad"],
                 (r["memory_grad"] or {}).get("temp_bytes", 0) / 2**20, r["grad_finite"]) for r in gr["vs_horizon"]]
        md.append(_table(["horizon s", "steps", "checkpoint", "forward s", "gradient s", "ratio", "compile fwd s",
                          "compile grad s", "grad temp MiB", "finite"], rows))
        md.append("![gradient vs horizon](gradient_horizon.png)\n")
    hp = res.get("hot_path")
    if hp:
        md.append("## Hot path: profile and prototypes\n")
        md.append("Controller (29) on planar arms runs the closed-form hot path (`mrmjax/_closed_form.py`: "
                  "structure-of-arrays columns, 2×2 algebra written out, fusion barriers); the generic pipeline "
                  "(robot interface, per-agent laws vmapped) serves everything else and is the *before* row of the "
                  "whole-rollout tables. The stage profile below is of that generic pipeline.\n")
        st = hp["stages"]
        md.append(f"Stages of the generic pipeline `evaluate_generic` (c29, {st['dtype']}, batch {st['batch']}), each compiled alone; "
                  "`sin+cos` counts the transcendentals in XLA's optimised program against those the traced "
                  "program asks for.\n")
        rows = [(name, r["ns_per_agent"], r["flops_per_agent"], r["fusions"], r["sine"] + r["cosine"], r["trig_in_program"])
                for name, r in st["stages"].items()]
        md.append(_table(["stage", "ns / agent", "flops / agent", "fusions", "sin+cos in HLO", "sin+cos asked"], rows))
        hl = hp.get("hlo_rk4_step")
        if hl:
            md.append(f"\nOne RK4 step ({hl['dtype']}, batch {hl['batch']}) as XLA compiles it: the closed form without "
                      "barriers keeps many times the transcendentals the program asks for (XLA's CPU fusion recomputes "
                      "producers inside every consumer fusion); fusion barriers remove the duplication.\n")
            rows = [(name, r["ns_per_agent_step"], r["flops_per_agent"], r["fusions"], r["sine"] + r["cosine"],
                     r["trig_in_program"]) for name, r in hl["cases"].items()]
            md.append(_table(["RK4 step", "ns / agent-step", "flops / agent-step", "fusions", "sin+cos in HLO",
                              "sin+cos asked"], rows))
        for d in DTYPES:
            v = hp.get(f"variants_{d}")
            if not v:
                continue
            md.append(f"\nWhole rollout, {d}, batch {v['batch']}, {v['steps']} steps, same run:\n")
            rows = [(name, r["agent_steps_per_s"], r["speedup_vs_mrmjax"], r["compile_s"], r["max_abs_diff"])
                    for name, r in v["variants"].items()]
            md.append(_table(["variant", "agent-steps/s", "× mrmjax", "compile s", "max |Δ error norm| vs mrmjax"], rows))
        gc = hp.get("gradient_checkpointing")
        if gc:
            md.append(f"\nCheckpointing policy of the RK4 rollout on the library's vector field "
                      f"(`_rollout_variants.py`; horizon {gc['horizon']:g} s, batch {gc['batch']}, {gc['dtype']}):\n")
            rows = [(name, r["forward_s"]["median"], r["grad_s"]["median"], r["grad_over_forward"], r["compile_s_grad"],
                     (r["grad_temp_bytes"] or 0) / 2**20) for name, r in gc["policies"].items()]
            md.append(_table(["checkpoint", "forward s", "gradient s", "ratio", "compile grad s", "grad temp MiB"], rows))
        g = hp.get("gradient_prototype")
        if g:
            md.append(f"\nBenchmark prototype (barriers, (N, B)) gradient / forward: {g['grad_over_forward']:.2f} "
                      f"(compile {g['compile_s_forward']:.1f} s / {g['compile_s_grad']:.1f} s).\n")
    return "\n".join(md)


_T0 = time.perf_counter()


def _log(msg: str) -> None:
    print(f"[{time.perf_counter() - _T0:7.1f} s] {msg}", flush=True)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument("--small", action="store_true", help="reduced grids (checks the script in a few minutes)")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "results.json")
    ap.add_argument("--markdown", type=pathlib.Path, default=HERE / "RESULTS.md")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite RESULTS.md and plots from --out")
    args = ap.parse_args(argv)

    if args.markdown_only:
        res = json.loads(args.out.read_text())
    else:
        only = [s for s in args.only.split(",") if s]
        bad = set(only) - set(SECTIONS)
        if bad:
            raise SystemExit(f"--only: unknown section(s) {sorted(bad)}; choose from {', '.join(SECTIONS)}")
        use_every_core()
        res = dict(machine=machine(), small=args.small, sections=only)
        if args.out.exists():  # keep sections measured before and not re-run now
            try:
                old = json.loads(args.out.read_text())
                res.update({k: v for k, v in old.items() if k in SECTIONS and k not in only})
            except (json.JSONDecodeError, OSError):
                pass
        for name in only:
            t0 = time.perf_counter()
            if name == "flops":
                res[name] = section_flops(res.get("throughput"), args.small)
            else:
                res[name] = globals()[f"section_{name}"](args.small)
            res.setdefault("section_wall_s", {})[name] = time.perf_counter() - t0
            write_json(args.out, res)
        res["wall_s"] = time.perf_counter() - _T0
        write_json(args.out, res)
    made = plots(res, args.markdown.parent)  # beside the Markdown that shows them
    args.markdown.write_text(markdown(res))
    _log(f"wrote {args.out}, {args.markdown}" + (f", {', '.join(made)}" if made else ""))
    return res


if __name__ == "__main__":
    main()
