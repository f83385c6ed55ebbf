"""The headline figures on whatever accelerator JAX finds,
in under 8 minutes; writes ``benchmarks/gpu.json``. Run it through
``benchmarks/gpu.sh`` on the lent machine (nothing to install there: its
image has JAX with CUDA, NumPy, SciPy, optax and matplotlib).

    PYTHONPATH=. python benchmarks/gpu.py [--out benchmarks/gpu.json] [--budget 420] [--small]

Figures, as ``quick.py`` defines them but on the default backend:
``agent_steps_per_s_{f32,f64}_c29`` against the batch (1,024 to 65,536;
controller (29), Simulation 2's team after its stiff phase, fixed-step RK4 at
1e-3 s, ``mrmjax.rollout_batch``), ``grad_over_forward`` (reverse-mode
gradient of the tuning cost over a 1 s rollout, batch 16, checkpointed),
and ``scipy_speedup`` (mrmjax per-scenario throughput at a batch of
16,384 over SciPy RK45's on the host, both within 1e-4 m of a tight
reference). Each section is skipped, and says so, once ``--budget`` seconds
have passed; the batch grid stops growing once one rollout takes over 30 s.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import _measure  # noqa: E402
from _common import HERE, machine, write_json  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "gpu.json")
    ap.add_argument("--budget", type=float, default=420.0, help="seconds after which the remaining sections are skipped")
    ap.add_argument("--small", action="store_true", help="small batches (checks the script on a CPU in a minute or two)")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    elapsed = lambda: time.perf_counter() - t_start
    log = lambda msg: print(f"[{elapsed():6.1f} s] {msg}", flush=True)
    res: dict = dict(machine=machine(), backend=jax.default_backend(), devices=[str(d) for d in jax.devices()],
                     figures={}, details={}, skipped=[])
    fig, det = res["figures"], res["details"]
    log(f"backend {res['backend']}: {res['devices']}")
    batches = (256, 1024) if args.small else (1024, 4096, 16384, 65536)

    for name, dtype in (("f32", jnp.float32), ("f64", jnp.float64)):
        rows = []
        for batch in batches:
            if elapsed() > args.budget:
                res["skipped"].append(f"throughput {name} batch {batch}")
                continue
            r = _measure.throughput("c29", 4, batch, dtype, steps=100, repeats=3, min_total=0.5)
            rows.append(r)
            log(f"throughput {name} batch {batch}: {r['agent_steps_per_s']:.3g} agent-steps/s "
                f"(compile {r['compile_s']:.1f} s, finite {r['all_finite']})")
            if r["seconds"]["median"] > 30.0:
                break
        det[f"throughput_{name}_c29"] = rows
        if rows:
            best = max(rows, key=lambda r: r["agent_steps_per_s"])
            fig[f"agent_steps_per_s_{name}_c29"] = best["agent_steps_per_s"]
            fig[f"agent_steps_per_s_{name}_c29_batch"] = best["batch"]

    if elapsed() < args.budget:
        r = _measure.gradient_cost(horizon=1.0, batch=16, dtype=jnp.float64, checkpoint=True, repeats=3)
        det["gradient"] = r
        fig.update(grad_over_forward=r["grad_over_forward"], compile_s_forward=r["compile_s_forward"],
                   compile_s_grad=r["compile_s_grad"])
        log(f"grad/forward {r['grad_over_forward']:.2f}, compile {r['compile_s_forward']:.1f} / {r['compile_s_grad']:.1f} s")
    else:
        res["skipped"].append("gradient")

    if elapsed() < args.budget:
        r = _measure.scipy_comparison(batch=256 if args.small else 16384, n_check=2, repeats=2,
                                      dtypes=(jnp.float32, jnp.float64))
        det["scipy_comparison"] = r
        fig["scipy_speedup"] = r.get("scipy_speedup")
        log(f"scipy speedup: {fig['scipy_speedup']} with {(r.get('mrmjax') or {}).get('method')}")
    else:
        res["skipped"].append("scipy_comparison")

    res["wall_s"] = elapsed()
    write_json(args.out, dict(fig, **res))
    log(f"wrote {args.out}" + (f"; skipped past the budget: {res['skipped']}" if res["skipped"] else ""))
    return res


if __name__ == "__main__":
    main()
