"""Convergence of the paper's four scenarios, per time window.

The observer's solution is unique before 3 s and after 10 s and not between
(spec section 11). So every run is compared per window, 0-3 s, 3-10 s and
10-20 s, by the largest |Δv̂| (Simulation 1, m/s) or |ΔX| (Simulations 2 and 3,
m) over the window's save times (every 0.01 s), all agents and components:

* successive refinements of fixed-step RK4 (plain, and for Simulations 2 and 3
  also ``locate_switches=True``), each against the next finer one: this shows
  where the reference has converged, and by how much it moves;
* the default integrator (the scenario's ``[integrator]``), and the previous
  default (:data:`PREVIOUS_DEFAULT`), against the reference (and the finest
  run of the other family). Inside 3-10 s the spread between step sizes is a property of the
  observer (the Filippov solution is not unique there), not an error.

Fixed-step runs are expensive and do not change with the code of the default
integrator: each is computed once and cached as ``CACHE/<scenario>__<label>.npz``
(``--cache``, default ``/tmp/refs``); the default integrator runs every time.

    python experiments/convergence.py [--cache /tmp/refs] [--out out/convergence.json]
        [--scenarios sim1a sim1b sim2 sim3] [--refs-only] [--no-refs-compute]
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

WINDOWS = {"0-3 s": (0.0, 3.0), "3-10 s": (3.0, 10.0), "10-20 s": (10.0, 20.0)}

#: Fixed-step plans, coarse to fine (the last is the reference). Simulation 1:
#: the steps of spec section 11 (factor 4). Simulations 2 and 3: the schedules
#: of spec section 7, every step divided by 1, 4, 16 (Simulation 3: 1, 4).
_SIM1 = [(f"rk4 {dt:g}", mrmjax.RK4(dt=dt)) for dt in (2.5e-4, 6.25e-5, 1.5625e-5, 3.90625e-6, 9.765625e-7)]
_SIM1_LOC = [(f"located {dt:g}", mrmjax.RK4(dt=dt, locate_switches=True)) for dt in (6.25e-5, 1.5625e-5, 3.90625e-6)]
_S2 = mrmjax.RK4(dt=1e-3, schedule=((1.0, 2.5e-5),))
_S3 = mrmjax.RK4(dt=5e-4, schedule=((1.0, 6.25e-6), (2.0, 5e-5)))


def _ladder(base: mrmjax.RK4, factors, located: bool):
    import dataclasses
    runs = []
    for f in factors:
        integ = dataclasses.replace(base.refined(f), locate_switches=located)
        steps = "/".join(f"{h:g}" for _, h in integ.schedule) + f"/{integ.dt:g}"
        runs.append((f"{'located' if located else 'rk4'} {steps}", integ))
    return runs


PLANS = {
    "sim1a": {"plain": _SIM1, "located": _SIM1_LOC},
    "sim1b": {"plain": _SIM1, "located": _SIM1_LOC},
    "sim2": {"plain": _ladder(_S2, (1, 4, 16, 64), False), "located": _ladder(_S2, (4, 16), True)},
    "sim3": {"plain": _ladder(_S3, (1, 4, 16), False), "located": _ladder(_S3, (4,), True)},
}
#: The reference of each scenario: the finest plain RK4 run; for Simulation 2
#: the finest located one (plain RK4 does not converge there after 10 s:
#: successive differences 2.4e-4, 1.3e-4, 1.9e-4; located: 7.4e-6).
REFERENCE = {name: plan["plain"][-1][0] for name, plan in PLANS.items()} | {"sim2": PLANS["sim2"]["located"][-1][0]}


#: The default before the switches were located (commit 7a1b340): the observer's
#: signs sampled at the stages, its accuracy set by h_max = 5e-4.
PREVIOUS_DEFAULT = mrmjax.Adaptive(locate_switches=False, h_max=5e-4)


def _key(sc) -> str:
    return "vhat" if sc.params.controller == "observer" else "X"


def _save_vhat(p, s, t):
    return s.vhat


def _save_x(p, s, t):
    return mrmjax.measure(p, s)[0]


def run(sc, integrator) -> dict:
    save = _save_vhat if _key(sc) == "vhat" else _save_x
    t0 = time.perf_counter()
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, save_every=sc.save_every, integrator=integrator, save=save)
    jax.block_until_ready(sol)
    wall = time.perf_counter() - t0
    return dict(ts=np.asarray(sol.ts), ys=np.asarray(sol.ys), wall_s=wall, steps=int(sol.health.accepted_steps),
                rejected=int(sol.health.rejected_steps), nonfinite=bool(sol.health.nonfinite))


def cached(name: str, label: str, integrator, cache: pathlib.Path, compute: bool) -> dict | None:
    path = cache / f"{name}__{label.replace(' ', '_').replace('/', '-')}.npz"
    if path.exists():
        z = np.load(path)
        return {k: (z[k] if z[k].ndim else z[k].item()) for k in z.files}
    if not compute:
        return None
    r = run(mrmjax.load_scenario(name), integrator)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **r)
    print(f"  computed {name} {label}: {r['wall_s']:.1f} s, {r['steps']} steps", flush=True)
    return r


def windows(a: dict, b: dict) -> dict:
    """Largest |a − b| per window (agents and components pooled)."""
    d = np.abs(a["ys"] - b["ys"]).reshape(len(a["ts"]), -1).max(-1)
    ts = a["ts"]
    out = {}
    for w, (lo, hi) in WINDOWS.items():
        m = (ts > lo) & (ts <= hi) if lo > 0 else (ts <= hi)
        out[w] = float(d[m].max())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", type=pathlib.Path, default=pathlib.Path("/tmp/refs"))
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/convergence.json"))
    ap.add_argument("--scenarios", nargs="*", default=list(PLANS))
    ap.add_argument("--refs-only", action="store_true", help="compute the missing references, no default run")
    ap.add_argument("--no-refs-compute", action="store_true", help="use only cached references")
    args = ap.parse_args()
    t_all = time.perf_counter()
    report, lines = {}, []
    head = "| scenario | run | vs | " + " | ".join(WINDOWS) + " | steps | wall s |"
    lines += [head, "|" + " --- |" * (head.count("|") - 1)]
    for name in args.scenarios:
        sc = mrmjax.load_scenario(name)
        runs = {}
        for family, plan in PLANS[name].items():
            for label, integ in plan:
                r = cached(name, label, integ, args.cache, not args.no_refs_compute)
                if r is not None:
                    runs[label] = (family, r)
        ref_label = REFERENCE[name]
        rows = []
        if ref_label in runs:
            ref = runs[ref_label][1]
            for family, plan in PLANS[name].items():
                labels = [lb for lb, _ in plan if lb in runs]
                for lb, nxt in zip(labels, labels[1:] + [None]):
                    other = nxt if nxt is not None else (ref_label if lb != ref_label else None)
                    if other is None:
                        continue
                    rows.append(dict(run=lb, vs=other, windows=windows(runs[lb][1], runs[other][1]),
                                     steps=int(runs[lb][1]["steps"]), wall_s=float(runs[lb][1]["wall_s"])))
        if not args.refs_only:
            finest = {plan[-1][0] for plan in PLANS[name].values() if plan[-1][0] in runs}
            for label, integ in (("default", sc.integrator), ("previous default", PREVIOUS_DEFAULT)):
                r = run(sc, integ)
                for other in [ref_label] + sorted(finest - {ref_label}):
                    rows.append(dict(run=label, vs=other, steps=r["steps"], rejected=r["rejected"], wall_s=r["wall_s"],
                                     windows=windows(r, runs[other][1]) if other in runs else None))
        report[name] = dict(compared=_key(sc), reference=ref_label, rows=rows)
        for row in rows:
            cells = " | ".join(f"{row['windows'][w]:.2g}" if row["windows"] else "—" for w in WINDOWS)
            lines.append(f"| {name} | {row['run']} | {row['vs']} | {cells} | {row['steps']} | {row['wall_s']:.1f} |")
        print("\n".join(lines[-len(rows):]) if rows else f"{name}: no rows", flush=True)
    print("\n" + "\n".join(lines))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report["wall_s"] = time.perf_counter() - t_all
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"\nwrote {args.out} ({report['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
