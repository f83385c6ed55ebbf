"""Health-aware statistics of a sweep: non-finite and diverged scenarios are
counted and reported, and left out of every mean and quantile."""

from __future__ import annotations

import numpy as np


def healthy(cols: dict) -> np.ndarray:
    """Scenarios whose trajectory stayed finite and did not diverge."""
    return ~cols["nonfinite"].astype(bool) & ~cols["diverged"].astype(bool)


def describe(x: np.ndarray, mask: np.ndarray) -> dict:
    """``n, mean, median, p95`` of ``x[mask]`` over its finite entries
    (``None`` where there are none)."""
    v = np.asarray(x, np.float64)[np.asarray(mask, bool)]
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None}
    return {"n": int(v.size), "mean": float(np.mean(v)), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95))}


def summary(cols: dict, n_scenarios: int) -> dict:
    """The ``summary.json`` body: counts, then final tracking error and settling
    time (settled, healthy scenarios only) overall and per team size; with
    ``[implementation]`` columns (``impl_*``), each drawn value's range under
    ``implementation`` and the same blocks per control period under
    ``by_control_period`` (up to 16 distinct periods)."""
    def block(sel):
        ok = healthy(cols) & sel
        settled = ok & np.isfinite(cols["settling_time"])
        return {"n": int(sel.sum()), "n_nonfinite": int((cols["nonfinite"].astype(bool) & sel).sum()),
                "n_diverged": int((cols["diverged"].astype(bool) & sel).sum()), "n_settled": int(settled.sum()),
                "final_error": describe(cols["final_error"], ok), "settling_time": describe(cols["settling_time"], settled),
                "peak_torque": describe(cols["peak_torque"], ok), "min_w": describe(cols["min_w"], ok)}

    if not cols:
        return {"n_scenarios": n_scenarios, "n_complete": 0, "n_nonfinite": 0, "n_diverged": 0, "n_settled": 0}
    every = np.ones(cols["index"].shape, bool)
    top = block(every)
    out = {"n_scenarios": int(n_scenarios), "n_complete": top.pop("n"), **top}
    out["by_n_agents"] = {str(int(n)): block(cols["n_agents"] == n) for n in np.unique(cols["n_agents"])}
    drawn = sorted(k for k in cols if k.startswith("impl_") and k != "impl_seed")
    if drawn:  # [implementation]: the drawn values' ranges, and the same blocks per control period
        out["implementation"] = {k[len("impl_"):]: {"min": float(np.min(cols[k])), "max": float(np.max(cols[k])),
                                                    "n_distinct": int(np.unique(cols[k]).size)} for k in drawn}
        periods = np.unique(cols["impl_control_period"])
        if periods.size <= 16:
            out["by_control_period"] = {f"{t:g}": block(cols["impl_control_period"] == t) for t in periods}
    return out
