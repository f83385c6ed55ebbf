"""The adaptive task-space controller without task-space velocity,
Eqs. (40)-(44) (spec section 5), per agent, and the law
:class:`FilteredVelocity` built from it (the layout as in
:mod:`mrmjax.laws.measured`)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from mrmjax._linalg import matvec, sr_solve, tmatvec
from mrmjax.laws._base import Law, Out
from mrmjax.laws.measured import reference_velocity


def modified_reference_acceleration(robot, gains, w0, mu0, q, qd, vhat, dvhat, ahat_k, dak, qd_mr, e, e_hat_dot):
    """Eq. (42): the right-hand side ``q̈_mr`` of the modified reference state.

    ``e_hat_dot = Σ_j a_ij (X̂̇_i − X̂̇_j)`` with ``X̂̇_i = Ĵ_i q̇_i`` and ``X̂̇_0 = Ẋ0``;
    ``dĴ/dt`` along ``(q̇, dâ_k/dt)`` by forward-mode AD.

    Returns:
      ``(q̈_mr, w)``.
    """
    jhat, djhat = jax.jvp(robot.jacobian, (q, ahat_k), (qd, dak))
    k5, k6 = gains.k5, gains.k6
    rhs = dvhat + k6 * vhat - k5 * e_hat_dot - matvec(djhat, qd_mr) - k5 * k6 * e
    qdd, w = sr_solve(jhat, rhs, w0, mu0)
    return qdd - k6 * qd_mr, w


def filtered_velocity_law(robot, gains, w0, mu0, q, qd, x, vhat, dvhat, ahat_k, ahat_d, z, wk, qd_mr, e, e_hat_dot):
    """Controller (43) with filters (40)-(41), reference (42) and adaptation (44).

    Filter realisation (spec section 5): ``dz/dt = λ1 (X − z)``, ``y = λ1 (X − z)``,
    ``dW/dt = λ1 (Y_k − W)``.

    Returns:
      ``(τ, dâ_k/dt, dâ_d/dt, dz/dt, dW/dt, q̈_mr, w)``.
    """
    lam = gains.lambda1
    y = lam * (x - z)
    dz = y
    dw = lam * (robot.kinematic_regressor(q, qd) - wk)
    dak = -gains.gamma3 * gains.gamma4 * tmatvec(wk, matvec(wk, ahat_k) - y)  # (44)
    qdd_mr, w = modified_reference_acceleration(robot, gains, w0, mu0, q, qd, vhat, dvhat, ahat_k, dak, qd_mr, e, e_hat_dot)
    r = qd - qd_mr
    yd = robot.dynamic_regressor(q, qd, qd_mr, qdd_mr)
    tau = matvec(yd, ahat_d) - gains.alpha * r  # (43)
    dad = -gains.gamma1 * tmatvec(yd, r)  # (44)
    return tau, dak, dad, dz, dw, qdd_mr, w


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FilteredState:
    """Per agent: the estimates ``ahat_d, ahat_k``, the filters ``z`` ``(n_x, ...)``
    and ``W`` ``(n_x, n_k, ...)`` of (40)-(41), and the modified reference
    ``qd_mr`` ``(n_q, ...)`` of (42)."""

    ahat_d: jax.Array
    ahat_k: jax.Array
    z: jax.Array
    W: jax.Array
    qd_mr: jax.Array


@dataclasses.dataclass(frozen=True)
class FilteredVelocity(Law):
    """Controller (43) with filters (40)-(41), reference (42) and adaptation
    (44): positions only (no measured ``Ẋ``); it broadcasts ``X`` and
    ``X̂̇ = Ĵ q̇``, and reads ``v, dv`` from its estimator."""

    name: ClassVar[str] = "c43"
    label: ClassVar[str] = "controller (43)"
    gain_names: ClassVar[tuple] = ("k5", "k6", "alpha", "gamma1", "gamma3", "gamma4", "lambda1")
    default_gains: ClassVar[dict] = {"k5": 10.0, "k6": 10.0, "alpha": 20.0, "gamma1": 3.0, "gamma3": 1.0,
                                     "gamma4": 1.0, "lambda1": 10.0}
    messages: ClassVar[dict] = {"X": 0, "Xhatd": 1}
    reads: ClassVar[tuple] = ("q", "qd", "X")
    needs: ClassVar[tuple] = ("v", "dv")
    initial: ClassVar[tuple] = ("ahat_k", "ahat_d")
    records: ClassVar[tuple] = ("ahat_d", "ahat_k")
    exact_filters: ClassVar[bool] = True

    def init(self, model, gains, given, inputs, shared):
        """``z(0) = X(0)``, ``W(0) = 0``, ``q̇_mr(0) = Ĵ⁻¹ (v̂ − k5 Σ_j a_ij (X_i − X_j))`` (spec section 5)."""
        ahat_k = given["ahat_k"]
        qd_mr = reference_velocity(model, inputs.q, ahat_k, inputs.upstream["v"], inputs.sums["X"], gains.k5,
                                   shared.w0, shared.mu0)[0]
        wk = jnp.zeros((inputs.x.shape[0], ahat_k.shape[0]) + inputs.x.shape[1:], inputs.x.dtype)
        return FilteredState(ahat_d=given["ahat_d"], ahat_k=ahat_k, z=inputs.x, W=wk, qd_mr=qd_mr)

    def message_values(self, model, gains, inputs, state):
        return {"X": inputs.x, "Xhatd": matvec(model.jacobian(inputs.q, state.ahat_k), inputs.qd)}

    def rates(self, model, gains, inputs, state, shared):
        s = state
        tau, dak, dad, dz, dw, qdd_mr, w = filtered_velocity_law(
            model, gains, shared.w0, shared.mu0, inputs.q, inputs.qd, inputs.x, inputs.upstream["v"],
            inputs.upstream["dv"], s.ahat_k, s.ahat_d, s.z, s.W, s.qd_mr, inputs.sums["X"], inputs.sums["Xhatd"])
        return Out(rates=FilteredState(ahat_d=dad, ahat_k=dak, z=dz, W=dw, qd_mr=qdd_mr), tau=tau, w=w)

    def sampled_update(self, gains, state, rates, h, exact=False):
        """Forward Euler; ``exact``: the filters ``z, W`` advanced by their
        exact step with the input held, ``z + (1 − e^{−λ1 h})/λ1 ż``."""
        new = super().sampled_update(gains, state, rates, h)
        if not exact:
            return new
        lam = gains.lambda1
        safe = jnp.where(lam > 0, lam, 1.0)
        step = jnp.where(lam > 0, -jnp.expm1(-safe * h) / safe, h)
        return dataclasses.replace(new, z=state.z + step * rates.z, W=state.W + step * rates.W)
