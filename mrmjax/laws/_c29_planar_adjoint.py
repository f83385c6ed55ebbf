"""Controller (29)/(30) and the plant on columns, from what the measurement
and the observer give them, with a hand-written reverse-mode derivative:
:func:`control_and_plant`.

It is the element-wise part of :func:`mrmjax.laws._c29_planar.c29_rates`: the
kinematic adaptation, the estimated Jacobian and its time derivative, the
singularity-robust inverse ``Ĵᵀ (Ĵ Ĵᵀ + μ² I)⁻¹`` and its exact time derivative,
``q̇_r`` and ``q̈_r``, the torque and the dynamic adaptation, and the plant's
2×2 solve. The part that couples agents (the consensus errors, linear) and the
trigonometry stay with ``c29_rates`` and its automatic derivative.

:func:`control_and_plant_hand_vjp` is the same function under
``jax.custom_vjp``: its backward pass is the adjoint of the 2×2 algebra
written out (``Ĵ``'s cotangent gathered from every product it enters; the
solve's cotangents ``f̄ = M⁻¹ q̈̄``, ``M̄ = −f̄ q̈ᵀ``; each gain's cotangent
summed over the agents and the batch once per call; fusion barriers where
the backward pass shares a cotangent among many consumers). It has no forward-mode
rule (``custom_vjp``), so it serves only the batched fixed-step field
(:class:`mrmjax.laws._c29_planar.ColumnField` with ``hand_vjp``), never a ``jax.jvp``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mrmjax._linalg import fusion_barrier

#: The inputs of :func:`control_and_plant` that are columns (the agents, and the batch if any).
COLUMNS = ("s1", "c1", "s2", "c2", "s12", "c12", "qd1", "qd2", "v1", "v2", "dv1", "dv2", "ak1", "ak2",
           "e1", "e2", "de1", "de2", "xdot", "ydot")
#: The inputs shared by the columns or per agent (broadcast against them).
SHARED = ("k4", "alpha", "gamma1", "gamma2", "w0", "mu0")


def control_and_plant(x: dict, ad: tuple, th: tuple, lim, t_bar) -> tuple[dict, tuple]:
    """``(out, dad)``: ``out`` holds ``qdd1, qdd2, dak1, dak2, tau1, tau2, w2``
    (``w2 = det(Ĵ)²``), ``dad`` the dynamic estimates' rates, at the columns
    ``x`` (:data:`COLUMNS` and :data:`SHARED`), the dynamic estimates ``ad``,
    the true dynamic parameters ``th`` (3, or 5 with gravity) and the torque
    limits ``lim`` (a pair, or None); ``t_bar`` is the time that
    :func:`~mrmjax.solvers._integrate.fusion_barrier` conditions on."""
    return _forward(x, ad, th, lim, t_bar)[0]


def _forward(x, ad, th, lim, t_bar):
    bar = lambda *xs: fusion_barrier(t_bar, xs)
    s1, c1, s2, c2, s12, c12 = (x[k] for k in ("s1", "c1", "s2", "c2", "s12", "c12"))
    qd1, qd2, v1, v2, dv1, dv2 = (x[k] for k in ("qd1", "qd2", "v1", "v2", "dv1", "dv2"))
    ak1, ak2, e1, e2, de1, de2, xdot, ydot = (x[k] for k in ("ak1", "ak2", "e1", "e2", "de1", "de2", "xdot", "ydot"))
    k4, alpha, gamma1, gamma2, w0, mu0 = (x[k] for k in SHARED)
    gravity = len(th) == 5
    w12 = qd1 + qd2

    # Kinematic adaptation (30): dâk/dt = -Γ2 Y_kᵀ (Y_k âk - Ẋ), Y_k of Eq. (6).
    y11, y12, y21, y22 = -s1 * qd1, -s12 * w12, c1 * qd1, c12 * w12
    r1 = y11 * ak1 + y12 * ak2 - xdot
    r2 = y21 * ak1 + y22 * ak2 - ydot
    p1, p2 = y11 * r1 + y21 * r2, y12 * r1 + y22 * r2
    dak1, dak2 = -gamma2 * p1, -gamma2 * p2

    # Estimated Jacobian Ĵ = J(q; âk) and its derivative along (q̇, dâk/dt).
    j11, j12 = -ak1 * s1 - ak2 * s12, -ak2 * s12
    j21, j22 = ak1 * c1 + ak2 * c12, ak2 * c12
    dj12 = -dak2 * s12 - ak2 * c12 * w12
    dj22 = dak2 * c12 - ak2 * s12 * w12
    dj11 = -dak1 * s1 - ak1 * c1 * qd1 + dj12
    dj21 = dak1 * c1 - ak1 * s1 * qd1 + dj22

    # Singularity-robust inverse (spec section 6) Ĵᵀ S⁻¹, S = Ĵ Ĵᵀ + μ² I, and dS/dt;
    # det S0 = (det Ĵ)² from det Ĵ itself (exact 0 where the columns are parallel).
    sa, sb, sc = j11 * j11 + j12 * j12, j11 * j21 + j12 * j22, j21 * j21 + j22 * j22
    dsa = 2 * (j11 * dj11 + j12 * dj12)
    dsb = dj11 * j21 + j11 * dj21 + dj12 * j22 + j12 * dj22
    dsc = 2 * (j21 * dj21 + j22 * dj22)
    dj = j11 * j22 - j12 * j21
    w2 = dj * dj
    kk = dj11 * j22 + j11 * dj22 - dj12 * j21 - j12 * dj21
    dw2 = 2 * dj * kk
    pp, qq = mu0 * mu0, w0 * w0
    damped = w2 < qq
    mu2 = jnp.where(damped, pp * (1.0 - w2 / qq), 0.0)
    dmu2 = jnp.where(damped, -pp / qq * dw2, 0.0)
    ma, mc, dma, dmc = sa + mu2, sc + mu2, dsa + dmu2, dsc + dmu2
    det = ma * mc - sb * sb
    ddet = dma * mc + ma * dmc - 2 * sb * dsb
    ia, ib, ic = mc / det, -sb / det, ma / det  # S⁻¹ = [[ia, ib], [ib, ic]]
    dia, dib, dic = (dmc - ia * ddet) / det, (-dsb - ib * ddet) / det, (dma - ic * ddet) / det
    ia, ib, ic, dia, dib, dic, w2 = bar(ia, ib, ic, dia, dib, dic, w2)

    # q̇_r = Ĵᵀ S⁻¹ u, u = v̂ - k4 e (26); q̈_r its exact time derivative (27).
    u1, u2 = v1 - k4 * e1, v2 - k4 * e2
    du1, du2 = dv1 - k4 * de1, dv2 - k4 * de2
    g1, g2 = ia * u1 + ib * u2, ib * u1 + ic * u2
    dg1 = dia * u1 + dib * u2 + ia * du1 + ib * du2
    dg2 = dib * u1 + dic * u2 + ib * du1 + ic * du2
    qr1, qr2 = j11 * g1 + j21 * g2, j12 * g1 + j22 * g2
    qrr1 = dj11 * g1 + dj21 * g2 + j11 * dg1 + j21 * dg2
    qrr2 = dj12 * g1 + dj22 * g2 + j12 * dg1 + j22 * dg2
    qr1, qr2, qrr1, qrr2 = bar(qr1, qr2, qrr1, qrr2)

    # Torque (29) and dynamic adaptation (30), Y_d of Eq. (3) (row 1's first entry is 0).
    rr1, rr2 = qd1 - qr1, qd2 - qr2  # (28)
    row0 = [qrr1, c2 * (2 * qrr1 + qrr2) - s2 * (qd2 * qr1 + w12 * qr2), qrr2]
    row1 = [None, c2 * qrr1 + s2 * qd1 * qr1, qrr1 + qrr2]
    if gravity:
        row0 += [c1, c12]
        row1 += [None, c12]
    tau1 = _sum([a * b for a, b in zip(row0, ad)]) - alpha * rr1
    tau2 = _sum([a * b for a, b in zip(row1, ad) if a is not None]) - alpha * rr2
    dad = tuple(-gamma1 * (a * rr1 if b is None else a * rr1 + b * rr2) for a, b in zip(row0, row1))

    # Plant (1) with the true parameters: q̈ = M⁻¹ (τ - C q̇ - G), τ clipped to the limits if any.
    tau1a, tau2a = (tau1, tau2) if lim is None else (jnp.clip(tau1, -lim[0], lim[0]), jnp.clip(tau2, -lim[1], lim[1]))
    m11, m12, m22 = th[0] + 2 * th[1] * c2, th[2] + th[1] * c2, th[2]
    h = th[1] * s2
    f1 = tau1a + h * qd2 * qd1 + h * w12 * qd2
    f2 = tau2a - h * qd1 * qd1
    if gravity:
        f1 = f1 - (th[3] * c1 + th[4] * c12)
        f2 = f2 - th[4] * c12
    dm = m11 * m22 - m12 * m12
    qdd1, qdd2 = (m22 * f1 - m12 * f2) / dm, (m11 * f2 - m12 * f1) / dm

    out = dict(qdd1=qdd1, qdd2=qdd2, dak1=dak1, dak2=dak2, tau1=tau1, tau2=tau2, w2=w2)
    res = dict(locals())
    for k in ("x", "ad", "th", "lim", "t_bar", "bar", "out", "dad", "row0", "row1", "gravity"):
        res.pop(k)
    return (out, dad), (res, row0, row1)


def _sum(xs):
    out = xs[0]
    for v in xs[1:]:
        out = out + v
    return out


def _sum_to(a, like):
    """``a`` summed over the axes that broadcasting added to ``like``'s shape."""
    shape, dtype = jnp.shape(like), jnp.result_type(like)  # a cotangent takes its primal's dtype, as JAX's do
    if a.shape == shape:
        return a.astype(dtype)
    lead = a.ndim - len(shape)
    axes = tuple(range(lead)) + tuple(lead + i for i, n in enumerate(shape) if n == 1 and a.shape[lead + i] != 1)
    return jnp.sum(a, axis=axes).reshape(shape).astype(dtype)


def _backward(x, ad, th, lim, t_bar, res, row0, row1, ct):
    (o, dad_bar) = ct
    r = res
    # Fusion barriers (as the forward's) at the cotangents of q̇_r and q̈_r, of
    # S⁻¹ and its rate, and of Ĵ and its rate: without them XLA's CPU fusion
    # recomputes them in every consumer (benchmarks/RESULTS.md, the hand-written VJP).
    bar = lambda *xs: fusion_barrier(t_bar, xs)
    gravity = len(th) == 5
    k4, alpha, gamma1, gamma2 = (x[k] for k in ("k4", "alpha", "gamma1", "gamma2"))
    qd1, qd2, s1, c1, s2, c2, s12, c12 = (x[k] for k in ("qd1", "qd2", "s1", "c1", "s2", "c2", "s12", "c12"))
    ak1, ak2, w12 = x["ak1"], x["ak2"], r["w12"]
    zero = jnp.zeros_like(r["qdd1"])

    # Plant: f̄ = M⁻¹ q̈̄ (M symmetric), M̄ = −f̄ q̈ᵀ.
    dm = r["dm"]
    F1 = (r["m22"] * o["qdd1"] - r["m12"] * o["qdd2"]) / dm
    F2 = (r["m11"] * o["qdd2"] - r["m12"] * o["qdd1"]) / dm
    M11, M22 = -F1 * r["qdd1"], -F2 * r["qdd2"]
    M12 = -(F1 * r["qdd2"] + F2 * r["qdd1"])
    H = F1 * (qd2 * qd1 + w12 * qd2) - F2 * qd1 * qd1
    h = r["h"]
    qd1b = F1 * h * qd2 - 2 * F2 * h * qd1
    qd2b = F1 * h * (qd1 + w12)
    w12b = F1 * h * qd2
    s2b = th[1] * H
    c2b = th[1] * (2 * M11 + M12)
    thb = [M11, 2 * c2 * M11 + c2 * M12 + s2 * H, M12 + M22]
    c1b, c12b = zero, zero
    if gravity:
        c1b = -F1 * th[3]
        c12b = -(F1 + F2) * th[4]
        thb += [-F1 * c1, -(F1 + F2) * c12]
    if lim is None:
        T1, T2, limb = o["tau1"] + F1, o["tau2"] + F2, None
    else:
        tau1, tau2 = r["tau1"], r["tau2"]
        in1, in2 = jnp.abs(tau1) < lim[0], jnp.abs(tau2) < lim[1]
        T1 = o["tau1"] + jnp.where(in1, F1, 0.0)
        T2 = o["tau2"] + jnp.where(in2, F2, 0.0)
        limb = (jnp.where(in1, 0.0, jnp.sign(tau1) * F1), jnp.where(in2, 0.0, jnp.sign(tau2) * F2))

    # Torque and dynamic adaptation.
    rr1, rr2 = r["rr1"], r["rr2"]
    adb = [T1 * a + (0.0 if b is None else T2 * b) for a, b in zip(row0, row1)]
    R0 = [T1 * a_ - gamma1 * d * rr1 for a_, d in zip(ad, dad_bar)]
    R1 = [None if b is None else T2 * a_ - gamma1 * d * rr2 for a_, b, d in zip(ad, row1, dad_bar)]
    alphab = -(T1 * rr1 + T2 * rr2)
    gamma1b = -_sum([d * (a * rr1 if b is None else a * rr1 + b * rr2) for a, b, d in zip(row0, row1, dad_bar)])
    rr1b = -alpha * T1 - gamma1 * _sum([d * a for a, d in zip(row0, dad_bar)])
    rr2b = -alpha * T2 - gamma1 * _sum([d * b for b, d in zip(row1, dad_bar) if b is not None])
    qr1, qr2, qrr1, qrr2 = r["qr1"], r["qr2"], r["qrr1"], r["qrr2"]
    qrr1b = R0[0] + 2 * c2 * R0[1] + c2 * R1[1] + R1[2]
    qrr2b = c2 * R0[1] + R0[2] + R1[2]
    c2b = c2b + (2 * qrr1 + qrr2) * R0[1] + qrr1 * R1[1]
    s2b = s2b - (qd2 * qr1 + w12 * qr2) * R0[1] + qd1 * qr1 * R1[1]
    qd2b = qd2b - s2 * qr1 * R0[1]
    w12b = w12b - s2 * qr2 * R0[1]
    qd1b = qd1b + s2 * qr1 * R1[1] + rr1b
    qd2b = qd2b + rr2b
    qr1b = -s2 * qd2 * R0[1] + s2 * qd1 * R1[1] - rr1b
    qr2b = -s2 * w12 * R0[1] - rr2b
    if gravity:
        c1b = c1b + R0[3]
        c12b = c12b + R0[4] + R1[4]
    qr1b, qr2b, qrr1b, qrr2b = bar(qr1b, qr2b, qrr1b, qrr2b)

    # q̇_r, q̈_r.
    g1, g2, dg1, dg2 = r["g1"], r["g2"], r["dg1"], r["dg2"]
    j11, j12, j21, j22 = r["j11"], r["j12"], r["j21"], r["j22"]
    dj11, dj12, dj21, dj22 = r["dj11"], r["dj12"], r["dj21"], r["dj22"]
    J11 = qr1b * g1 + qrr1b * dg1
    J21 = qr1b * g2 + qrr1b * dg2
    J12 = qr2b * g1 + qrr2b * dg1
    J22 = qr2b * g2 + qrr2b * dg2
    DJ11, DJ21, DJ12, DJ22 = qrr1b * g1, qrr1b * g2, qrr2b * g1, qrr2b * g2
    G1 = j11 * qr1b + j12 * qr2b + dj11 * qrr1b + dj12 * qrr2b
    G2 = j21 * qr1b + j22 * qr2b + dj21 * qrr1b + dj22 * qrr2b
    DG1, DG2 = j11 * qrr1b + j12 * qrr2b, j21 * qrr1b + j22 * qrr2b

    ia, ib, ic, dia, dib, dic = (r[k] for k in ("ia", "ib", "ic", "dia", "dib", "dic"))
    u1, u2, du1, du2 = r["u1"], r["u2"], r["du1"], r["du2"]
    IA = G1 * u1 + DG1 * du1
    IB = G1 * u2 + G2 * u1 + DG1 * du2 + DG2 * du1
    IC = G2 * u2 + DG2 * du2
    DIA, DIB, DIC = DG1 * u1, DG1 * u2 + DG2 * u1, DG2 * u2
    u1b = ia * G1 + ib * G2 + dia * DG1 + dib * DG2
    u2b = ib * G1 + ic * G2 + dib * DG1 + dic * DG2
    du1b, du2b = ia * DG1 + ib * DG2, ib * DG1 + ic * DG2
    IA, IB, IC, DIA, DIB, DIC = bar(IA, IB, IC, DIA, DIB, DIC)
    e1, e2, de1, de2 = x["e1"], x["e2"], x["de1"], x["de2"]
    k4b = -(e1 * u1b + e2 * u2b + de1 * du1b + de2 * du2b)

    # S⁻¹ and its derivative.
    det, ddet, ma, mc, dma, dmc, sb, dsb = (r[k] for k in ("det", "ddet", "ma", "mc", "dma", "dmc", "sb", "dsb"))
    inv_det = 1.0 / det
    DMC = DIA * inv_det
    DSB = -DIB * inv_det
    DMA = DIC * inv_det
    DDET = -(ia * DIA + ib * DIB + ic * DIC) * inv_det
    IA, IB, IC = IA - ddet * DIA * inv_det, IB - ddet * DIB * inv_det, IC - ddet * DIC * inv_det
    DET = -(dia * DIA + dib * DIB + dic * DIC + ia * IA + ib * IB + ic * IC) * inv_det
    MC = IA * inv_det + dma * DDET + ma * DET
    SB = -IB * inv_det - 2 * dsb * DDET - 2 * sb * DET
    MA = IC * inv_det + dmc * DDET + mc * DET
    DMA, DMC = DMA + mc * DDET, DMC + ma * DDET
    DSB = DSB - 2 * sb * DDET
    SA, SC, MU2, DSA, DSC, DMU2 = MA, MC, MA + MC, DMA, DMC, DMA + DMC
    pp, qq, w2, dw2, damped = r["pp"], r["qq"], r["w2"], r["dw2"], r["damped"]
    W2 = o["w2"] + jnp.where(damped, -pp / qq * MU2, 0.0)
    DW2 = jnp.where(damped, -pp / qq * DMU2, 0.0)
    PP = jnp.where(damped, (1.0 - w2 / qq) * MU2 - dw2 / qq * DMU2, 0.0)
    QQ = jnp.where(damped, pp / (qq * qq) * (w2 * MU2 + dw2 * DMU2), 0.0)
    mu0b, w0b = 2 * x["mu0"] * PP, 2 * x["w0"] * QQ
    dj, kk = r["dj"], r["kk"]
    DJ = 2 * dj * W2 + 2 * kk * DW2
    KK = 2 * dj * DW2
    # Ĵ's and dĴ/dt's cotangents from det Ĵ, its rate, S and dS/dt.
    J11 = J11 + j22 * DJ + dj22 * KK + 2 * dj11 * DSA + dj21 * DSB + 2 * j11 * SA + j21 * SB
    J22 = J22 + j11 * DJ + dj11 * KK + 2 * dj22 * DSC + dj12 * DSB + 2 * j22 * SC + j12 * SB
    J12 = J12 - j21 * DJ - dj21 * KK + 2 * dj12 * DSA + dj22 * DSB + 2 * j12 * SA + j22 * SB
    J21 = J21 - j12 * DJ - dj12 * KK + 2 * dj21 * DSC + dj11 * DSB + 2 * j21 * SC + j11 * SB
    DJ11 = DJ11 + j22 * KK + 2 * j11 * DSA + j21 * DSB
    DJ22 = DJ22 + j11 * KK + 2 * j22 * DSC + j12 * DSB
    DJ12 = DJ12 - j21 * KK + 2 * j12 * DSA + j22 * DSB
    DJ21 = DJ21 - j12 * KK + 2 * j21 * DSC + j11 * DSB
    J11, J12, J21, J22, DJ11, DJ12, DJ21, DJ22 = bar(J11, J12, J21, J22, DJ11, DJ12, DJ21, DJ22)

    # dĴ/dt, then Ĵ.
    dak1, dak2 = r["dak1"], r["dak2"]
    DJ12, DJ22 = DJ12 + DJ11, DJ22 + DJ21
    DAK1 = o["dak1"] - s1 * DJ11 + c1 * DJ21
    DAK2 = o["dak2"] - s12 * DJ12 + c12 * DJ22
    s1b = -dak1 * DJ11 - ak1 * qd1 * DJ21 - ak1 * J11
    c1b = c1b - ak1 * qd1 * DJ11 + dak1 * DJ21 + ak1 * J21
    ak1b = -c1 * qd1 * DJ11 - s1 * qd1 * DJ21 - s1 * J11 + c1 * J21
    qd1b = qd1b - ak1 * (c1 * DJ11 + s1 * DJ21)
    s12b = -dak2 * DJ12 - ak2 * w12 * DJ22 - ak2 * (J11 + J12)
    c12b = c12b - ak2 * w12 * DJ12 + dak2 * DJ22 + ak2 * (J21 + J22)
    ak2b = -c12 * w12 * DJ12 - s12 * w12 * DJ22 - s12 * (J11 + J12) + c12 * (J21 + J22)
    w12b = w12b - ak2 * (c12 * DJ12 + s12 * DJ22)

    # Kinematic adaptation.
    y11, y12, y21, y22, r1, r2 = (r[k] for k in ("y11", "y12", "y21", "y22", "r1", "r2"))
    gamma2b = -(DAK1 * r["p1"] + DAK2 * r["p2"])
    R1_ = -gamma2 * (DAK1 * y11 + DAK2 * y12)
    R2_ = -gamma2 * (DAK1 * y21 + DAK2 * y22)
    Y11 = -gamma2 * DAK1 * r1 + ak1 * R1_
    Y21 = -gamma2 * DAK1 * r2 + ak1 * R2_
    Y12 = -gamma2 * DAK2 * r1 + ak2 * R1_
    Y22 = -gamma2 * DAK2 * r2 + ak2 * R2_
    ak1b = ak1b + y11 * R1_ + y21 * R2_
    ak2b = ak2b + y12 * R1_ + y22 * R2_
    s1b = s1b - qd1 * Y11
    c1b = c1b + qd1 * Y21
    s12b = s12b - w12 * Y12
    c12b = c12b + w12 * Y22
    qd1b = qd1b - s1 * Y11 + c1 * Y21
    w12b = w12b - s12 * Y12 + c12 * Y22
    qd1b, qd2b = qd1b + w12b, qd2b + w12b

    xb = dict(s1=s1b, c1=c1b, s2=s2b, c2=c2b, s12=s12b, c12=c12b, qd1=qd1b, qd2=qd2b, v1=u1b, v2=u2b,
              dv1=du1b, dv2=du2b, ak1=ak1b, ak2=ak2b, e1=-k4 * u1b, e2=-k4 * u2b, de1=-k4 * du1b, de2=-k4 * du2b,
              xdot=-R1_, ydot=-R2_, k4=k4b, alpha=alphab, gamma1=gamma1b, gamma2=gamma2b, w0=w0b, mu0=mu0b)
    xb = {k: _sum_to(v, x[k]) for k, v in xb.items()}
    adb = tuple(_sum_to(v, a) for v, a in zip(adb, ad))
    thb = tuple(_sum_to(v, t) for v, t in zip(thb, th))
    limb = None if lim is None else tuple(_sum_to(v, l_) for v, l_ in zip(limb, lim))
    return xb, adb, thb, limb, jnp.zeros_like(t_bar)


@jax.custom_vjp
def control_and_plant_hand_vjp(x: dict, ad: tuple, th: tuple, lim, t_bar) -> tuple[dict, tuple]:
    """:func:`control_and_plant`, its reverse-mode derivative written by hand."""
    return _forward(x, ad, th, lim, t_bar)[0]


def _fwd(x, ad, th, lim, t_bar):
    out, (res, row0, row1) = _forward(x, ad, th, lim, t_bar)
    return out, (x, ad, th, lim, t_bar, res, row0, row1)


def _bwd(saved, ct):
    return _backward(*saved, ct)


control_and_plant_hand_vjp.defvjp(_fwd, _bwd)
