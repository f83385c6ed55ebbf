"""The peers mrmjax is timed against, on the same vector field written in
NumPy (:mod:`_closed_form`):

* :func:`scipy_solve`: SciPy ``solve_ivp`` (RK45), one scenario at a time, in a
  Python loop — what a user of the paper would write;
* :func:`numpy_rk4`: fixed-step classical RK4 vectorised over the batch with
  NumPy.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

import _closed_form as cf


def scipy_solve(p: dict, y0: tuple, t_span: tuple, t_eval: np.ndarray, rtol: float, atol: float,
                budget_s: float | None = None, method: str = "RK45") -> dict:
    """Integrate one scenario (``y0``: components of shape ``(N,)``) with
    ``solve_ivp`` (RK45 unless ``method`` says otherwise).

    Returns ``dict(X, Y (T, N) at t_eval, t_reached, nfev, seconds, success)``.
    With ``budget_s`` the run is abandoned once that much wall time has
    passed; ``t_reached`` then says how far it got (the latest time the
    vector field was evaluated at) and ``X`` is None.
    """
    n = y0[0].shape[-1]
    m = len(y0)
    t_start = time.perf_counter()
    reached = [t_span[0]]

    class OutOfTime(Exception):
        pass

    def rhs(t, y):
        if budget_s is not None and time.perf_counter() - t_start > budget_s:
            raise OutOfTime
        comps = tuple(y.reshape(m, n))
        dy, _ = cf.vector_field(np, p, comps, t)
        reached[0] = max(reached[0], t)
        nfev[0] += 1
        return np.concatenate(dy)

    nfev = [0]
    try:
        sol = solve_ivp(rhs, t_span, np.concatenate(y0), method=method, t_eval=t_eval, rtol=rtol, atol=atol)
    except OutOfTime:
        seconds = time.perf_counter() - t_start
        return dict(X=None, t=None, t_reached=float(reached[0]), nfev=nfev[0], seconds=seconds, success=False)
    seconds = time.perf_counter() - t_start
    comps = tuple(sol.y.reshape(m, n, -1).transpose(0, 2, 1))
    x, y = cf.task_position(np, p, comps)
    return dict(X=np.stack([x, y], -1), t=sol.t, t_reached=float(sol.t[-1]) if sol.t.size else float(reached[0]),
                nfev=int(sol.nfev), seconds=seconds, success=bool(sol.success) and sol.status == 0)


def numpy_rk4(p: dict, y0: tuple, horizon: float, dt: float, save_every: float) -> tuple[tuple, np.ndarray]:
    """Fixed-step RK4 over the whole batch (components ``(B, N)``), NumPy.

    Returns ``(final components, X (T, B, N, 2) at every save time after 0)``.
    """
    n_int = int(round(horizon / save_every))
    n_sub = max(1, round(save_every / dt))
    h = save_every / n_sub
    y, xs = y0, []
    for k in range(n_int):
        for j in range(n_sub):
            y, _ = cf.rk4_step(np, p, y, k * save_every + j * h, h)
        x, yy = cf.task_position(np, p, y)
        xs.append(np.stack([x, yy], -1))
    return y, np.stack(xs)
