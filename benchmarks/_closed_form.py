"""Controller (29) network, planar two-link arms, written out in closed form on
structure-of-arrays state: every scalar component is its own array of shape
``(..., N)``, so the same code serves one scenario or a batch ``(B, N)``.

Array-module generic (``xp`` is ``numpy`` or ``jax.numpy``):

* with NumPy it is the vector field of the peers (SciPy ``solve_ivp`` one
  scenario at a time; a vectorised fixed-step RK4 over the batch);
* with ``jax.numpy`` it is the bare prototype of the library's hot path
  (``mrmjax/_closed_form.py``, which came from it), measured beside it in
  ``benchmarks/profile_hot_path.py``.

It is kept apart from ``mrmjax/_closed_form.py`` on purpose: the SciPy and
NumPy peers need an array-module-generic field, and an independent
transcription checks the library's (``check``).

It is the same vector field as ``mrmjax.vector_field`` for ``controller =
"c29"`` (checked to round-off in ``check``): the singularity-robust inverse,
its exact time derivative (what ``jax.jvp`` gives ``mrmjax``) by the product
rule, Cramer's rule for every 2×2 solve, no small-matrix arrays.

State components, in order (``COMPONENTS``): ``q1 q2 qd1 qd2 v1 v2 xi1 xi2
ad1 ad2 ad3 ak1 ak2`` (``z, W, qd_mr`` are constant under controller (29)).
"""

from __future__ import annotations

import numpy as np

COMPONENTS = ("q1", "q2", "qd1", "qd2", "v1", "v2", "xi1", "xi2", "ad1", "ad2", "ad3", "ak1", "ak2")


def params_dict(params, xp=np, agents_first: bool = False):
    """The numbers the closed form needs, from an ``mrmjax.Params`` (c29, planar2).

    ``agents_first``: per-agent vectors shaped ``(N, 1)``, for components laid
    out ``(N, B)`` (batch minor) instead of ``(B, N)``.
    """
    if params.controller != "c29" or getattr(params.robot, "gravity", False) or params.sign_eps != 0.0:
        raise ValueError("the closed form covers controller c29, planar2 without gravity, exact sgn")
    g = params.gains
    a = np.asarray(params.graph.adjacency)
    f = lambda v: xp.asarray(np.asarray(v))
    if agents_first:
        f0 = f
        f = lambda v: f0(np.asarray(v)[:, None] if np.ndim(v) == 1 else v)
    ak, ad, base = np.asarray(params.a_k), np.asarray(params.a_d), np.asarray(params.base)
    return dict(A=f(a), deg=f(a.sum(-1)), b=f(params.graph.leader_access),
                k1=f(g.k1), k2=f(g.k2), k3=f(g.k3), k4=f(g.k4), alpha=f(g.alpha), gamma1=f(g.gamma1),
                gamma2=f(g.gamma2), w0=f(params.w0), mu0=f(params.mu0),
                l1=f(ak[:, 0]), l2=f(ak[:, 1]), th1=f(ad[:, 0]), th2=f(ad[:, 1]), th3=f(ad[:, 2]),
                bx=f(base[:, 0]), by=f(base[:, 1]),
                cx=f(params.leader.center[0]), cy=f(params.leader.center[1]), rad=f(params.leader.radius),
                om=f(params.leader.omega), ph=f(params.leader.phase))


def from_state(state, xp=np):
    """``mrmjax.State`` (agent axis second to last per leaf) -> tuple of components."""
    s = lambda a, i: xp.asarray(np.asarray(a)[..., i])
    return (s(state.q, 0), s(state.q, 1), s(state.qd, 0), s(state.qd, 1), s(state.vhat, 0), s(state.vhat, 1),
            s(state.xi, 0), s(state.xi, 1), s(state.ahat_d, 0), s(state.ahat_d, 1), s(state.ahat_d, 2),
            s(state.ahat_k, 0), s(state.ahat_k, 1))


def vector_field(xp, p: dict, y: tuple, t, barrier=None, agents_first: bool = False, angle_sum: bool = False):
    """``(dy/dt, w)`` with ``w = |det Ĵ|`` per agent; ``y`` as ``COMPONENTS``.

    ``barrier`` (a factory ``t -> (xs -> xs)`` such as :func:`fusion_barrier`)
    is applied to the intermediate groups marked ``bar(...)`` below, so XLA
    materialises them once instead of recomputing them inside every consumer
    fusion. ``agents_first``: the components are ``(N, B)`` and ``p`` came from
    ``params_dict(..., agents_first=True)``. ``angle_sum``: ``sin, cos(q1 + q2)``
    from those of ``q1`` and ``q2`` (four transcendentals instead of six).
    """
    bar = barrier(t) if barrier else (lambda a: a)
    q1, q2, qd1, qd2, v1, v2, xi1, xi2, ad1, ad2, ad3, ak1, ak2 = y
    A, deg, b = p["A"], p["deg"], p["b"]

    def cons(z, z0):  # (H z - b z0)_i over the agent axis
        return deg * z - (A @ z if agents_first else z @ A) + b * (z - z0)

    th = p["om"] * t + p["ph"]
    ct, st = xp.cos(th), xp.sin(th)
    x0, y0 = p["cx"] + p["rad"] * ct, p["cy"] + p["rad"] * st
    xd0, yd0 = -p["rad"] * p["om"] * st, p["rad"] * p["om"] * ct

    # Observer (8)-(9).
    vb1, vb2 = cons(v1, xd0), cons(v2, yd0)
    dv1, dv2 = -(p["k1"] + 1.0) * v1 - xi1, -(p["k1"] + 1.0) * v2 - xi2
    dxi1, dxi2 = p["k2"] * vb1 + p["k3"] * xp.sign(vb1), p["k2"] * vb2 + p["k3"] * xp.sign(vb2)

    # Measurement with the true kinematics (4)-(5).
    s1, c1 = xp.sin(q1), xp.cos(q1)
    s2, c2 = xp.sin(q2), xp.cos(q2)
    if angle_sum:
        s12, c12 = s1 * c2 + c1 * s2, c1 * c2 - s1 * s2
    else:
        s12, c12 = xp.sin(q1 + q2), xp.cos(q1 + q2)
    s1, c1, s12, c12, s2, c2 = bar((s1, c1, s12, c12, s2, c2))
    w12 = qd1 + qd2
    l1, l2 = p["l1"], p["l2"]
    x = l1 * c1 + l2 * c12 + p["bx"]
    yy = l1 * s1 + l2 * s12 + p["by"]
    xdot = -(l1 * s1) * qd1 - l2 * s12 * w12
    ydot = l1 * c1 * qd1 + l2 * c12 * w12
    e1, e2 = cons(x, x0), cons(yy, y0)
    de1, de2 = cons(xdot, xd0), cons(ydot, yd0)
    e1, e2, de1, de2, xdot, ydot = bar((e1, e2, de1, de2, xdot, ydot))

    # Kinematic adaptation (30): dak = -Γ2 Y_kᵀ (Y_k âk - Ẋ).
    y11, y12, y21, y22 = -s1 * qd1, -s12 * w12, c1 * qd1, c12 * w12
    r1 = y11 * ak1 + y12 * ak2 - xdot
    r2 = y21 * ak1 + y22 * ak2 - ydot
    dak1 = -p["gamma2"] * (y11 * r1 + y21 * r2)
    dak2 = -p["gamma2"] * (y12 * r1 + y22 * r2)

    # Estimated Jacobian and its time derivative along (q̇, dâk/dt).
    j11, j12 = -ak1 * s1 - ak2 * s12, -ak2 * s12
    j21, j22 = ak1 * c1 + ak2 * c12, ak2 * c12
    dj12 = -dak2 * s12 - ak2 * c12 * w12
    dj22 = dak2 * c12 - ak2 * s12 * w12
    dj11 = -dak1 * s1 - ak1 * c1 * qd1 + dj12
    dj21 = dak1 * c1 - ak1 * s1 * qd1 + dj22

    # Singularity-robust inverse (spec section 6) and its derivative.
    sa = j11 * j11 + j12 * j12  # S0 = J Jᵀ = [[sa, sb], [sb, sc]]
    sb = j11 * j21 + j12 * j22
    sc = j21 * j21 + j22 * j22
    dsa = 2 * (j11 * dj11 + j12 * dj12)
    dsb = dj11 * j21 + j11 * dj21 + dj12 * j22 + j12 * dj22
    dsc = 2 * (j21 * dj21 + j22 * dj22)
    w2 = sa * sc - sb * sb
    dw2 = dsa * sc + sa * dsc - 2 * sb * dsb
    gap = 1.0 - w2 / (p["w0"] * p["w0"])
    damped = gap > 0
    mu2 = p["mu0"] ** 2 * xp.where(damped, gap, 0.0)
    dmu2 = xp.where(damped, -(p["mu0"] ** 2) / (p["w0"] * p["w0"]) * dw2, 0.0)
    ma, mc = sa + mu2, sc + mu2
    dma, dmc = dsa + dmu2, dsc + dmu2
    det = ma * mc - sb * sb
    ddet = dma * mc + ma * dmc - 2 * sb * dsb
    # S⁻¹ = [[mc, -sb], [-sb, ma]] / det ; its derivative by the quotient rule.
    ia, ib, ic = mc / det, -sb / det, ma / det
    dia = (dmc - ia * ddet) / det
    dib = (-dsb - ib * ddet) / det
    dic = (dma - ic * ddet) / det
    ia, ib, ic, dia, dib, dic, w2 = bar((ia, ib, ic, dia, dib, dic, w2))

    # q̇_r = Jᵀ S⁻¹ u, u = v̂ - k4 e; q̈_r its derivative, Eqs. (26)-(27).
    u1, u2 = v1 - p["k4"] * e1, v2 - p["k4"] * e2
    du1, du2 = dv1 - p["k4"] * de1, dv2 - p["k4"] * de2
    g1 = ia * u1 + ib * u2  # g = S⁻¹ u
    g2 = ib * u1 + ic * u2
    dg1 = dia * u1 + dib * u2 + ia * du1 + ib * du2
    dg2 = dib * u1 + dic * u2 + ib * du1 + ic * du2
    qr1 = j11 * g1 + j21 * g2
    qr2 = j12 * g1 + j22 * g2
    qrr1 = dj11 * g1 + dj21 * g2 + j11 * dg1 + j21 * dg2
    qrr2 = dj12 * g1 + dj22 * g2 + j12 * dg1 + j22 * dg2
    qr1, qr2, qrr1, qrr2 = bar((qr1, qr2, qrr1, qrr2))

    # Torque (29) and dynamic adaptation (30).
    rr1, rr2 = qd1 - qr1, qd2 - qr2
    yd11 = qrr1
    yd12 = c2 * (2 * qrr1 + qrr2) - s2 * (qd2 * qr1 + w12 * qr2)
    yd13 = qrr2
    yd22 = c2 * qrr1 + s2 * qd1 * qr1
    yd23 = qrr1 + qrr2
    tau1 = yd11 * ad1 + yd12 * ad2 + yd13 * ad3 - p["alpha"] * rr1
    tau2 = yd22 * ad2 + yd23 * ad3 - p["alpha"] * rr2
    dad1 = -p["gamma1"] * (yd11 * rr1)
    dad2 = -p["gamma1"] * (yd12 * rr1 + yd22 * rr2)
    dad3 = -p["gamma1"] * (yd13 * rr1 + yd23 * rr2)

    # Plant (1) with the true parameters: q̈ = M⁻¹ (τ - C q̇), Cramer's rule.
    t1, t2, t3 = p["th1"], p["th2"], p["th3"]
    m11, m12, m22 = t1 + 2 * t2 * c2, t3 + t2 * c2, t3
    h = t2 * s2
    f1 = tau1 + h * qd2 * qd1 + h * w12 * qd2
    f2 = tau2 - h * qd1 * qd1
    dm = m11 * m22 - m12 * m12
    qdd1 = (m22 * f1 - m12 * f2) / dm
    qdd2 = (m11 * f2 - m12 * f1) / dm

    dy = (qd1, qd2, qdd1, qdd2, dv1, dv2, dxi1, dxi2, dad1, dad2, dad3, dak1, dak2)
    return dy, xp.sqrt(xp.maximum(w2, 0.0))


def fusion_barrier(t):
    """A barrier for XLA's fusion pass: ``xs`` returned unchanged through a
    ``lax.cond`` on ``t == t`` (true unless ``t`` is NaN, when the other branch
    gives NaN, as everything would be then). XLA cannot fold the predicate, so
    it materialises ``xs`` once instead of recomputing its producers inside
    every consumer fusion (it duplicates even ``sin``/``cos`` otherwise).
    Differentiable; under a ``vmap`` that batches ``t`` it degrades to a
    ``select`` (correct, no barrier)."""
    import jax

    def bar(xs):
        return jax.lax.cond(t == t, lambda x: x, lambda x: jax.tree.map(lambda a: a * np.nan, x), xs)

    return bar


def rk4_step(xp, p, y, t, h, barrier=None, agents_first: bool = False, stage_barrier=None, angle_sum: bool = False):
    """One classical RK4 step of :func:`vector_field`; ``(y(t + h), w at (y, t))``.

    ``barrier``: factory applied inside the vector field (see :func:`vector_field`);
    ``stage_barrier``: factory applied to each stage derivative ``k1..k3``.
    """
    f = lambda yy, tt: vector_field(xp, p, yy, tt, barrier, agents_first, angle_sum)
    sb = stage_barrier(t) if stage_barrier else (lambda a: a)
    k1, w = f(y, t)
    k1 = sb(k1)
    k2, _ = f(tuple(a + (h / 2) * k for a, k in zip(y, k1)), t + h / 2)
    k2 = sb(k2)
    k3, _ = f(tuple(a + (h / 2) * k for a, k in zip(y, k2)), t + h / 2)
    k3 = sb(k3)
    k4, _ = f(tuple(a + h * k for a, k in zip(y, k3)), t + h)
    return tuple(a + (h / 6) * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)), w


def task_position(xp, p, y):
    """``(X, Y)`` per agent with the true kinematics."""
    q1, q2 = y[0], y[1]
    return (p["l1"] * xp.cos(q1) + p["l2"] * xp.cos(q1 + q2) + p["bx"],
            p["l1"] * xp.sin(q1) + p["l2"] * xp.sin(q1 + q2) + p["by"])


def check(params, state, t=0.0) -> float:
    """Largest relative difference between this vector field (NumPy, float64)
    and ``mrmjax.vector_field`` on ``state`` (unbatched)."""
    import mrmjax

    p = params_dict(params)
    dy, _ = vector_field(np, p, from_state(state), t)
    ref = from_state(mrmjax.vector_field(params, state, np.asarray(t)))
    return max(float(np.max(np.abs(a - r)) / max(1.0, float(np.max(np.abs(r))))) for a, r in zip(dy, ref))
