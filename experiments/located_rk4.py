"""Plain RK4 against RK4 that locates the observer's sign switches
(``RK4(locate_switches=True)``), on Simulation 2 from its state at t = 1 s.

Every run's X (every 0.05 s) against plain RK4 at 2.5e-5 s, the largest
difference in three windows: before the observer slides (t = 1-3 s, where
switches are isolated), the sliding onset (3-6 s, where they cluster) and
sliding (t > 8 s); the team and two perturbed copies, one compiled batch.

    python experiments/located_rk4.py [--horizon 19] [--out out/located_rk4.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax


def warm_batch(n_members: int = 3):
    """Simulation 2 at t = 1 s (stiff start at 2.5e-5 s), the leader phase-shifted
    by 1 s so a rollout from t = 0 continues it, and perturbed copies."""
    sc = mrmjax.load_scenario("sim2")
    sol = mrmjax.simulate(sc.params, sc.state0, 1.0, save_every=0.5, integrator=mrmjax.RK4(dt=2.5e-5),
                          save=lambda p, s, t: s.q)
    lead = sc.params.leader
    params = sc.params.replace(leader=dataclasses.replace(lead, phase=lead.phase + lead.omega * 1.0))
    rng = np.random.default_rng(0)
    s = sol.final
    states = jax.tree.map(lambda a: jnp.stack([a] * n_members), s)
    states = states.replace(q=states.q.at[1:].add(0.01 * rng.standard_normal((n_members - 1,) + s.q.shape)),
                            vhat=states.vhat.at[1:].add(0.01 * rng.standard_normal((n_members - 1,) + s.vhat.shape)))
    return params, states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=float, default=19.0, help="seconds after t = 1 s")
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/located_rk4.json"))
    args = ap.parse_args()
    params, states = warm_batch()
    save = lambda p, s, t: mrmjax.measure(p, s)[0]
    se = 0.05

    def run(dt, locate):
        integ = mrmjax.RK4(dt=dt, locate_switches=locate)
        fn = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, args.horizon, save_every=se, integrator=integ, save=save))
        t0 = time.perf_counter()
        xs = np.asarray(fn(params, states).ys)
        return xs, time.perf_counter() - t0

    ref, _ = run(2.5e-5, False)
    ts = 1.0 + np.arange(ref.shape[1]) * se
    windows = {"t 1-3 s": (ts <= 3.0), "t 3-6 s": (ts > 3.0) & (ts <= 6.0), "t > 8 s": ts > 8.0}
    rows = []
    for dt in (2.5e-3, 1e-3, 5e-4, 2.5e-4):
        for locate in (False, True):
            xs, secs = run(dt, locate)
            err = np.max(np.abs(xs - ref), axis=(0, 2, 3))
            row = dict(dt=dt, located=locate, seconds_incl_compile=secs, finite=bool(np.all(np.isfinite(xs))),
                       **{k: float(np.max(err[m])) for k, m in windows.items()})
            rows.append(row)
            print(f"dt {dt:<7g} {'located' if locate else 'plain  '}  " +
                  "  ".join(f"{k}: {row[k]:.2g}" for k in windows), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(reference="plain RK4 at 2.5e-5 s", horizon=args.horizon, rows=rows), indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
