"""The figures behind the written reading of a sweep (README_sweeps.md).

    python experiments/sweeps/reading.py runs/large [--json out.json]

Reads the chunks of a finished (or partial) sweep directory and prints, over
the runs that stayed finite and did not diverge: per team size, graph family
and leader count the settled fraction and final errors; how the final error
goes with λmin(H) and α; the median final relative error of â_k; the median
peak torque per family; the worst final errors, when the settled runs settled,
the non-finite runs and the runs that came near a singularity. Reads NumPy
chunks only (no rollout); seconds for 10,000 scenarios.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax.sweep import FAMILIES, load_columns


def _group(mask: np.ndarray, c: dict) -> dict:
    if not mask.any():
        return {"n": 0}
    med = lambda k: float(np.median(c[k][mask]))
    return {"n": int(mask.sum()), "settled_fraction": float(np.mean(np.isfinite(c["settling_time"][mask]))),
            "final_error_median": med("final_error"),
            "final_error_p95": float(np.quantile(c["final_error"][mask], 0.95)),
            "mean_final_error_median": med("mean_final_error"), "lambda_min_h_median": med("lambda_min_h"),
            "peak_torque_median": med("peak_torque")}


def reading(c: dict) -> dict:
    ok = ~c["nonfinite"].astype(bool) & ~c["diverged"].astype(bool)
    out = {"n_scenarios": int(c["index"].size), "n_ok": int(ok.sum()),
           "n_nonfinite": int(c["nonfinite"].sum()), "n_diverged": int(c["diverged"].sum())}
    out["all"] = _group(ok, c)
    out["by_n_agents"] = {int(n): _group(ok & (c["n_agents"] == n), c) for n in np.unique(c["n_agents"])}
    out["by_family"] = {FAMILIES[int(f)]: _group(ok & (c["family"] == f), c) for f in np.unique(c["family"])}
    out["by_n_leader"] = {int(b): _group(ok & (c["n_leader"] == b), c) for b in np.unique(c["n_leader"])}
    lam, logfe = c["lambda_min_h"][ok], np.log(c["final_error"][ok])
    out["corr_log_final_error_lambda_min_h"] = float(np.corrcoef(lam, logfe)[0, 1])
    edges = np.quantile(lam, np.linspace(0, 1, 6))
    q = np.clip(np.searchsorted(edges, c["lambda_min_h"], side="right") - 1, 0, 4)  # [lo, hi), last bin closed
    out["by_lambda_min_h_quintile"] = [
        {"lambda_min_h": [float(lo), float(hi)], **_group(ok & (q == k), c)}
        for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))]
    if "gain_alpha" in c and np.ptp(c["gain_alpha"]) > 0:
        a = c["gain_alpha"]
        q = np.quantile(a[ok], [0.25, 0.75])
        out["alpha_lowest_quarter"] = _group(ok & (a <= q[0]), c)
        out["alpha_highest_quarter"] = _group(ok & (a >= q[1]), c)
        out["corr_log_final_error_alpha"] = float(np.corrcoef(a[ok], logfe)[0, 1])
    fe, st = c["final_error"][ok], c["settling_time"][ok]
    out["final_error_max"] = float(np.max(fe))
    out["n_final_error_above_0.1"] = int(np.sum(fe > 0.1))
    horizon = float(np.nanmax(st[np.isfinite(st)])) if np.isfinite(st).any() else None
    out["n_settled"] = int(np.isfinite(st).sum())
    out["n_settled_before_horizon_minus_3s"] = int(np.sum(st < horizon - 3.0)) if horizon else 0
    out["corr_log_final_error_n_agents"] = float(np.corrcoef(c["n_agents"][ok], logfe)[0, 1])
    out["corr_log_final_error_n_leader"] = float(np.corrcoef(c["n_leader"][ok], logfe)[0, 1])
    cols = ("index", "n_agents", "family", "n_leader", "lambda_min_h", "gain_alpha", "min_w", "peak_torque", "final_error")
    row = lambda i: {k: (FAMILIES[int(c[k][i])] if k == "family" else c[k][i].item()) for k in cols if k in c}
    out["nonfinite_runs"] = [row(i) for i in np.nonzero(c["nonfinite"])[0]]
    out["near_singular_runs"] = [row(i) for i in np.nonzero(ok & (c["min_w"] < 1e-3))[0]]
    out["ahat_k_error_median"] = float(np.median(c["ahat_k_error"][ok]))
    out["min_w_min"] = float(np.min(c["min_w"][ok]))
    out["damping_active_fraction"] = float(np.mean(c["damping_active"][ok]))
    return out


def _print(r: dict) -> None:
    print(f"{r['n_scenarios']} scenarios: {r['n_ok']} finite and not diverged, {r['n_nonfinite']} non-finite, "
          f"{r['n_diverged']} diverged")
    def row(name: str, g: dict) -> None:
        if not g["n"]:
            print(f"  {name:<22} n 0")
            return
        print(f"  {name:<22} n {g['n']:>5}  settled {g['settled_fraction']:.3f}  final median "
              f"{g['final_error_median']:.4f} p95 {g['final_error_p95']:.4f}  agents' mean "
              f"{g['mean_final_error_median']:.4f}  λmin(H) {g['lambda_min_h_median']:.3f}  "
              f"peak τ {g['peak_torque_median']:.3g}")

    row("all", r["all"])
    for key, label in (("by_n_agents", "N = "), ("by_family", ""), ("by_n_leader", "leaders = ")):
        for k, g in r[key].items():
            row(f"{label}{k}", g)
    for g in r["by_lambda_min_h_quintile"]:
        row("λmin(H) {:.2f}-{:.2f}".format(*g["lambda_min_h"]), g)
    print(f"  corr(log final error, λmin(H)) {r['corr_log_final_error_lambda_min_h']:.3f}")
    if "alpha_lowest_quarter" in r:
        row("α lowest quarter", r["alpha_lowest_quarter"])
        row("α highest quarter", r["alpha_highest_quarter"])
        print(f"  corr(log final error, α) {r['corr_log_final_error_alpha']:.3f}")
    print(f"  corr(log final error, N) {r['corr_log_final_error_n_agents']:.3f}; "
          f"with leader count {r['corr_log_final_error_n_leader']:.3f}")
    print(f"  final error max {r['final_error_max']:.4f} m, {r['n_final_error_above_0.1']} runs above 0.1 m; "
          f"{r['n_settled_before_horizon_minus_3s']} of {r['n_settled']} settled runs settled > 3 s before the horizon")
    print(f"  median final relative error of â_k {r['ahat_k_error_median']:.3f}; min |det Ĵ| {r['min_w_min']:.2e}; "
          f"damping ever active in {r['damping_active_fraction']:.3%}")
    for key in ("nonfinite_runs", "near_singular_runs"):
        for x in r[key]:
            print(f"  {key[:-5]}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in x.items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    r = reading(load_columns(args.dir))
    _print(r)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
