"""Observables of a saved trajectory (pure NumPy on the arrays a rollout saved
with :func:`mrmjax.default_save`), and the per-scenario metrics of
``metrics.json``."""

from __future__ import annotations

import numpy as np

REPORT_TIMES = ("2", "5", "10", "20")


def tracking_error(ys: dict) -> np.ndarray:
    """``max_i ‖X_i − X0‖`` per sample, shape (T,)."""
    return np.max(np.linalg.norm(np.asarray(ys["X"]) - np.asarray(ys["X0"])[:, None], axis=-1), axis=-1)


def observer_error(ys: dict) -> np.ndarray:
    """``max_i ‖v̂_i − Ẋ0‖`` per sample, shape (T,)."""
    if "vhat" not in ys:  # a law that does not estimate the leader's velocity
        return np.full(np.shape(ys["Xd0"])[:1], np.nan)
    return np.max(np.linalg.norm(np.asarray(ys["vhat"]) - np.asarray(ys["Xd0"])[:, None], axis=-1), axis=-1)


def settle_time(ts: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First sample time after which ``err`` stays below ``threshold`` (None if never)."""
    above = np.nonzero(~(err < threshold))[0]
    if above.size == 0:
        return float(ts[0])
    last = above[-1]
    return None if last + 1 >= len(ts) else float(ts[last + 1])


def _at(ts, values, t: float):
    i = int(np.argmin(np.abs(ts - t)))
    if abs(ts[i] - t) > 1e-9 + 0.5 * (ts[1] - ts[0]):
        return None
    v = float(values[i])
    return v if np.isfinite(v) else None


def scenario_metrics(ts, ys: dict, health, horizon: float, *, plant: bool = True) -> dict:
    """The ``metrics.json`` object of one scenario (docs/scenarios.md, "Formats").

    ``plant=False`` (observer-only scenarios, whose arms do not move) reports
    the tracking figures as null.
    """
    ts = np.asarray(ts)
    obs, trk = observer_error(ys), tracking_error(ys)
    if not plant:
        trk = np.full_like(trk, np.nan)
    tau = np.abs(np.asarray(ys["tau"]))
    times = {k: float(k) for k in REPORT_TIMES} | {"end": float(ts[-1])}
    after = ts >= 1.0
    finite = lambda x: float(x) if np.isfinite(x) else None
    return {
        "observer_error": {k: _at(ts, obs, t) for k, t in times.items()},
        "tracking_error": {k: _at(ts, trk, t) for k, t in times.items()},
        "settle_time_1e-2": settle_time(ts, trk, 1e-2) if plant else None,
        "observer_settle_time_1e-3": settle_time(ts, obs, 1e-3),
        "peak_torque": finite(max(np.nanmax(tau), np.max(np.asarray(health.peak_torque)))),
        "peak_torque_sampled": finite(np.nanmax(tau)),
        "peak_torque_after_1s": finite(np.nanmax(tau[after])) if after.any() else None,
        "min_det_jhat": finite(np.min(np.asarray(health.min_w))),  # None: a law without Ĵ
        "damping_active": bool(np.any(np.asarray(health.damping_active))),
        "nonfinite": bool(health.nonfinite),
        "stalled": bool(health.stalled),
        "accepted_steps": int(health.accepted_steps),
        "rejected_steps": int(health.rejected_steps),
        "horizon": float(horizon),
    }
