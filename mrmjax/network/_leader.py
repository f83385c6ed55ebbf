"""The virtual leader ``X0(t)`` (spec sections 3 and 8; Assumption 1).

A leader is a pytree with a ``derivatives(t, order)`` method returning the
stack ``[X0, Ẋ0, Ẍ0, ...]`` of shape ``(order + 1, n_x)``. The observer's
gain condition (17) needs ``X0`` with bounded derivatives up to order 4
(``φ̇_d`` contains ``X0⁗``). In closed form: :class:`Circle` (the paper's, or
in any plane), :class:`Helix`, :class:`Lissajous` (a figure-eight among them),
:class:`Waypoints` (a C⁴ quintic spline). :class:`LeaderFunction` wraps any JAX
function of ``t`` and gets them by forward-mode autodiff. :func:`leader_from_config`
builds one from a scenario's ``[leader]`` table.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Circle:
    """``X0(t) = center + radius [cos(ω t + φ), sin(ω t + φ)]``; the paper's is
    ``center = [1, 1]``, ``radius = 0.5``, ``ω = 1``, ``φ = 0``.

    In another plane (3-D): ``axes`` (2, n_x), two orthonormal in-plane
    directions ``u, v``, and ``X0 = center + radius (cos θ u + sin θ v)``;
    ``axes = None`` is the plane's own ``x, y`` (2-D, the paper's formula).
    """

    center: jax.Array
    radius: jax.Array
    omega: jax.Array
    phase: jax.Array
    axes: jax.Array | None = None

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, n_x)``; for an array ``t``, ``(order + 1, n_x) + t.shape``."""
        theta = self.omega * t + self.phase
        center = jnp.reshape(self.center, self.center.shape + (1,) * jnp.ndim(t))
        c, s = jnp.cos(theta), jnp.sin(theta)
        turn = (lambda pair: pair) if self.axes is None else (lambda pair: jnp.einsum("a...,ax->x...", pair, self.axes))
        out = [center + self.radius * turn(jnp.stack([c, s]))]
        # d^k/dt^k [cos, sin](θ) = ω^k [cos, sin](θ + k π/2): the pair rotates by a quarter turn each time.
        for k in range(1, order + 1):
            c, s = -s, c
            out.append(self.radius * self.omega**k * turn(jnp.stack([c, s])))
        return jnp.stack(out)


def paper_circle(dtype=jnp.float64) -> Circle:
    return Circle(jnp.asarray([1.0, 1.0], dtype), jnp.asarray(0.5, dtype), jnp.asarray(1.0, dtype), jnp.asarray(0.0, dtype))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Helix:
    """A :class:`Circle` in the plane of ``circle.axes = (u, v)`` that rises
    along its normal ``u × v`` at ``rise`` [m/s]: ``X0 = circle(t) + rise t (u × v)``."""

    circle: Circle
    rise: jax.Array

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, 3)`` for a scalar ``t``."""
        u, v = self.circle.axes[0], self.circle.axes[1]
        normal = self.rise * jnp.cross(u, v)
        lift = jnp.stack([normal * t, normal] + [jnp.zeros_like(normal)] * (order - 1))[: order + 1]
        return self.circle.derivatives(t, order) + lift


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lissajous:
    """Per axis ``a``: ``X0_a = offset_a + amplitude_a sin(ω_a t + φ_a)``, all (n_x,).
    A figure-eight is ``ω = [w, 2w]`` (in a plane: a zero amplitude elsewhere)."""

    amplitude: jax.Array
    omega: jax.Array
    phase: jax.Array
    offset: jax.Array

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, n_x)`` for a scalar ``t``: ``d^k/dt^k sin θ = ω^k sin(θ + k π/2)``."""
        theta = self.omega * t + self.phase
        s, c = jnp.sin(theta), jnp.cos(theta)
        cycle = (s, c, -s, -c)
        out = [self.offset + self.amplitude * s]
        for k in range(1, order + 1):
            out.append(self.amplitude * self.omega**k * cycle[k % 4])
        return jnp.stack(out)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Waypoints:
    """A quintic spline through waypoints, continuous with its derivatives up
    to order 4 (so ``φ̇_d`` exists and ``X0⁗`` is bounded, Assumption 1): on
    segment ``j``, ``X0 = Σ_k coef[j, k] u^k``, ``u = (t − knots[j]) / h_j``.

    Build one with :func:`waypoints`. ``closed``: periodic with period
    ``knots[-1] − knots[0]`` (C⁴ at the wrap too); else rest to rest (zero
    velocity and acceleration at both ends; the last piece extends beyond).
    """

    knots: jax.Array  # (m + 1,)
    coef: jax.Array  # (m, 6, n_x)
    closed: bool = dataclasses.field(default=True, metadata=dict(static=True))

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, n_x)`` for a scalar ``t``."""
        t0, period = self.knots[0], self.knots[-1] - self.knots[0]
        tt = t0 + jnp.mod(t - t0, period) if self.closed else t
        j = jnp.clip(jnp.searchsorted(self.knots, tt, side="right") - 1, 0, self.coef.shape[0] - 1)
        h = self.knots[j + 1] - self.knots[j]
        u = (tt - self.knots[j]) / h
        c = self.coef[j]  # (6, n_x)
        out = []
        for d in range(order + 1):
            if d > 5:
                out.append(jnp.zeros_like(c[0]))
                continue
            # Horner on the d-th derivative's coefficients k!/(k − d)! c_k (no u**0, whose AD is NaN at u = 0).
            p = math.perm(5, d) * c[5]
            for k in range(4, d - 1, -1):
                p = p * u + math.perm(k, d) * c[k]
            out.append(p / h**d)
        return jnp.stack(out)


def quintic_spline(times, points, closed: bool) -> np.ndarray:
    """The coefficients (m, 6, n_x) of the C⁴ quintic spline through
    ``points`` (m + 1, n_x) at ``times`` (m + 1,), in each segment's ``u ∈ [0, 1]``.

    Per segment: the two end values; at each interior knot, derivatives 1-4
    equal from both sides; ``closed`` (``points[-1] = points[0]``): the same at
    the wrap, else derivatives 1 and 2 zero at both ends. ``6m`` linear
    equations, solved densely (load time, numpy)."""
    times, points = np.asarray(times, float), np.asarray(points, float)
    m, n_x = len(times) - 1, points.shape[1]
    h = np.diff(times)
    fall = lambda d, u: np.array([math.perm(k, d) * u ** (k - d) if k >= d else 0.0 for k in range(6)])
    a, rhs = np.zeros((6 * m, 6 * m)), np.zeros((6 * m, n_x))
    row = 0
    for j in range(m):
        for u, y in ((0.0, points[j]), (1.0, points[j + 1])):
            a[row, 6 * j:6 * j + 6], rhs[row] = fall(0, u), y
            row += 1
    joins = [(j, j + 1) for j in range(m - 1)] + ([(m - 1, 0)] if closed else [])
    for j, k in joins:  # p_j^(d)(1) / h_j^d = p_k^(d)(0) / h_k^d
        for d in range(1, 5):
            a[row, 6 * j:6 * j + 6] = fall(d, 1.0) / h[j] ** d
            a[row, 6 * k:6 * k + 6] -= fall(d, 0.0) / h[k] ** d
            row += 1
    if not closed:
        for j, u in ((0, 0.0), (m - 1, 1.0)):
            for d in (1, 2):
                a[row, 6 * j:6 * j + 6] = fall(d, u)
                row += 1
    return np.linalg.solve(a, rhs).reshape(m, 6, n_x)


def waypoints(points, times, *, closed: bool = True, dtype=jnp.float64) -> Waypoints:
    """A :class:`Waypoints` leader through ``points`` (n, n_x) at ``times``:
    ``n`` strictly increasing times for an open path, ``n + 1`` for a closed
    one (the last is when it is back at ``points[0]``)."""
    points = np.asarray(points, float)
    if closed:
        points = np.concatenate([points, points[:1]])
    coef = quintic_spline(times, points, closed)
    return Waypoints(jnp.asarray(times, dtype), jnp.asarray(coef, dtype), closed)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LeaderFunction:
    """Any JAX function ``fn(t) -> X0`` (shape ``(n_x,)``); derivatives by
    nested forward-mode AD. ``fn`` is static: a new function recompiles."""

    fn: Callable = dataclasses.field(metadata=dict(static=True))

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        fns = [self.fn]
        for _ in range(order):
            fns.append(jax.jacfwd(fns[-1]))
        return jnp.stack([f(t) for f in fns])


def observer_bounds(leader, k1: float, horizon: float, *, n_grid: int = 4001) -> tuple[float, float]:
    """The constants of Eq. (16): ``c1 = sup ‖φ_d‖`` and ``c2 = sup ‖φ̇_d‖`` over
    ``[0, horizon]``, ``φ_d = −X0⃛ − (k1 + 1) Ẍ0`` (spec section 3).

    Evaluated on a grid of ``n_grid`` points (exact for the circle, whose norms
    are constant); eager, for reports and checks.
    """
    ts = jnp.linspace(0.0, horizon, n_grid, dtype=jnp.float64)
    d = jax.vmap(lambda t: leader.derivatives(t, 4))(ts)  # (T, 5, n_x)
    phi = -d[:, 3] - (k1 + 1) * d[:, 2]
    phi_dot = -d[:, 4] - (k1 + 1) * d[:, 3]
    return float(np.max(np.linalg.norm(phi, axis=-1))), float(np.max(np.linalg.norm(phi_dot, axis=-1)))


# -- from a scenario's [leader] table --------------------------------------------------
class LeaderError(ValueError):
    """A ``[leader]`` table that does not describe a trajectory; ``dimension``:
    the error is about a point's dimension (the task's ``n_x``), which a
    caller may name."""

    def __init__(self, message: str, *, dimension: bool = False):
        super().__init__(message)
        self.dimension = dimension


#: The keys of each ``[leader]`` kind (besides ``kind``).
LEADER_KEYS = {
    "circle": ("center", "radius", "omega", "phase", "normal", "axes"),
    "helix": ("center", "radius", "omega", "phase", "normal", "axes", "rise"),
    "lissajous": ("amplitude", "omega", "phase", "offset"),
    "waypoints": ("points", "times", "period", "closed"),
}


def _vec(value, shape, key, *, dimension: bool = False):
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError, OverflowError):
        arr = None
    if arr is None or arr.shape != shape:
        got = "" if arr is None else f", got shape {arr.shape}"
        raise LeaderError(f"leader.{key} must be numbers of shape {shape}{got}", dimension=dimension)
    if not np.all(np.isfinite(arr)):
        raise LeaderError(f"leader.{key} contains NaN or inf")
    return arr


def _plane_axes(lead: dict, n_x: int, kind: str):
    """``(u, v)`` (2, n_x) from ``axes`` (checked orthonormal) or, in 3-D, from
    ``normal``: ``u`` the unit projection of the base ``x`` axis onto the plane
    (of ``y`` when ``|n_x| ≥ 0.9``), ``v = n × u``."""
    if "axes" in lead and "normal" in lead:
        raise LeaderError("leader: give one of axes (two in-plane directions) or normal, not both")
    if "axes" in lead:
        axes = _vec(lead["axes"], (2, n_x), "axes", dimension=True)
        gram = axes @ axes.T
        if not np.allclose(gram, np.eye(2), atol=1e-9):
            raise LeaderError(f"leader.axes must be two orthonormal rows (unit length, perpendicular); their "
                              f"products are {np.round(gram, 6).tolist()}: normalise them, or give leader.normal")
        return axes
    if "normal" in lead:
        if n_x != 3:
            raise LeaderError(f"leader.normal applies to a 3-D task; this task is {n_x}-D (use leader.axes)")
        n = _vec(lead["normal"], (3,), "normal")
        if np.linalg.norm(n) < 1e-12:
            raise LeaderError("leader.normal is zero; give the plane's normal direction")
        n = n / np.linalg.norm(n)
        e = np.eye(3)[0] if abs(n[0]) < 0.9 else np.eye(3)[1]
        u = e - (e @ n) * n
        u /= np.linalg.norm(u)
        return np.stack([u, np.cross(n, u)])
    if n_x == 3 or kind == "helix":
        raise LeaderError(f"leader: a {kind} in 3-D needs its plane: give leader.normal = [nx, ny, nz] or "
                          "leader.axes = [[u], [v]] (two orthonormal in-plane directions)")
    return None


def leader_from_config(lead: dict, n_x: int, *, horizon: float, dtype=jnp.float64):
    """A leader from a ``[leader]`` table (``kind`` and the keys of
    :data:`LEADER_KEYS`) for an ``n_x``-D task. Raises :class:`LeaderError`
    naming the key.

    - ``circle``: ``center`` (n_x), ``radius``, ``omega`` [rad/s], ``phase``;
      in 3-D its plane, by ``normal`` or ``axes`` (2 × n_x, orthonormal).
    - ``helix``: a 3-D circle plus ``rise`` [m/s] along ``u × v``.
    - ``lissajous``: per axis ``amplitude``, ``omega``, ``phase``, ``offset`` (n_x each).
    - ``waypoints``: ``points`` (n × n_x); ``closed`` (default true: periodic);
      ``times`` (n + 1 for a closed path, the last when it is back at the first
      point; n for an open one, spanning ``[0, horizon]``), or for a closed path
      ``period`` (equal spacing).
    """
    kind = lead.get("kind", "circle")
    if kind not in LEADER_KEYS:
        raise LeaderError(f"leader.kind = {kind!r} is unknown; choose one of {', '.join(LEADER_KEYS)}")
    extra = sorted(set(lead) - set(LEADER_KEYS[kind]) - {"kind"})
    if extra:
        raise LeaderError(f"leader.{extra[0]} does not apply to kind = {kind!r}; its keys are "
                          f"{', '.join(LEADER_KEYS[kind])}")
    need = {"circle": ("center", "radius", "omega"), "helix": ("center", "radius", "omega", "rise"),
            "lissajous": ("amplitude", "omega", "offset"), "waypoints": ("points",)}[kind]
    for key in need:
        if key not in lead:
            raise LeaderError(f"leader.{key} is missing: kind = {kind!r} needs {', '.join(need)}")
    as_ = lambda x: jnp.asarray(x, dtype)
    if kind in ("circle", "helix"):
        if kind == "helix" and n_x != 3:
            raise LeaderError(f"leader.kind = 'helix' needs a 3-D task; this task is {n_x}-D")
        center = _vec(lead["center"], (n_x,), "center", dimension=True)
        scalars = {k: _vec(lead.get(k, 0.0), (), k) for k in ("radius", "omega", "phase")}
        if scalars["radius"] < 0:
            raise LeaderError(f"leader.radius = {float(scalars['radius'])} must be ≥ 0")
        axes = _plane_axes(lead, n_x, kind)
        circle = Circle(as_(center), *(as_(scalars[k]) for k in ("radius", "omega", "phase")),
                        None if axes is None else as_(axes))
        return circle if kind == "circle" else Helix(circle, as_(_vec(lead["rise"], (), "rise")))
    if kind == "lissajous":
        vals = {k: _vec(lead.get(k, [0.0] * n_x), (n_x,), k, dimension=True)
                for k in ("amplitude", "omega", "phase", "offset")}
        return Lissajous(*(as_(vals[k]) for k in ("amplitude", "omega", "phase", "offset")))
    closed = lead.get("closed", True)
    if not isinstance(closed, bool):
        raise LeaderError(f"leader.closed must be true or false, got {closed!r}")
    try:
        pts = np.asarray(lead["points"], float) if isinstance(lead["points"], list) else None
    except (TypeError, ValueError, OverflowError):
        pts = None
    if pts is None or pts.ndim != 2 or pts.shape[1] != n_x:
        raise LeaderError(f"leader.points must be a list of {n_x}-D points (shape (n, {n_x})), got "
                          f"{None if pts is None else pts.shape}", dimension=True)
    pts = _vec(pts, pts.shape, "points")
    n = len(pts)
    if n < 2:
        raise LeaderError(f"leader.points has {n} waypoint; a {'closed' if closed else 'open'} path needs at least 2")
    if ("times" in lead) == ("period" in lead) and closed:
        raise LeaderError("leader: a closed path needs exactly one of times (n + 1 entries) or period (equal spacing)")
    if "period" in lead and not closed:
        raise LeaderError("leader.period applies to a closed path; an open one needs times (one per waypoint)")
    if "times" not in lead and not closed:
        raise LeaderError(f"leader.times is missing: an open path needs one time per waypoint ({n})")
    if "times" in lead:
        want = (f"{n + 1} increasing times (s), one per point plus one for the return to the first point "
                "(closed = true)" if closed else f"{n} increasing times (s), one per point (closed = false)")
        if not isinstance(lead["times"], list):
            raise LeaderError(f"leader.times must hold {want}; got {lead['times']!r}")
        if len(lead["times"]) != n + closed:
            raise LeaderError(f"leader.times must hold {want}; got {len(lead['times'])}")
        times = _vec(lead["times"], (n + closed,), "times")
    else:
        period = float(_vec(lead["period"], (), "period"))
        if not period > 0:
            raise LeaderError(f"leader.period = {period} must be > 0")
        times = np.linspace(0.0, period, n + 1)
    if np.any(np.diff(times) <= 0):
        raise LeaderError(f"leader.times must be strictly increasing, got {times.tolist()}")
    if not closed and (times[0] > 0 or times[-1] < horizon):
        raise LeaderError(f"leader.times spans [{times[0]:g}, {times[-1]:g}] s; an open path must cover the "
                          f"horizon [0, {horizon:g}] s (or set closed = true)")
    return waypoints(pts, times, closed=closed, dtype=dtype)
