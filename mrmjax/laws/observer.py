"""Distributed velocity observer, Eqs. (8)-(9) (spec section 3), and the
law :class:`DistributedObserver` built from them."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from mrmjax.laws._base import Law, Out


def sign(x: jax.Array, eps: float = 0.0) -> jax.Array:
    """``sgn`` with ``sgn(0) = 0``; ``eps > 0`` gives the smooth ``tanh(x / eps)``
    used only for gradient-based tuning, never for reporting."""
    if eps > 0.0:
        return jnp.tanh(x / eps)
    return jnp.sign(x)


def frozen_sign(x: jax.Array, eps: float, frozen=None) -> jax.Array:
    """:func:`sign`, except where ``frozen`` (same shape) holds a value that
    is not NaN: that value. An integrator that locates the observer's sign
    switches holds each sign fixed over a sub-step with it."""
    s = sign(x, eps)
    return s if frozen is None else jnp.where(jnp.isnan(frozen), s, frozen)


def switching_rates(k1, cons, lead, vhat, dvhat, dxi):
    """``(v̄, dv̄/dt, d²v̄/dt²)`` of Eq. (9) at a state where (8) gives
    ``dv̂/dt = dvhat`` and ``dξ/dt = dxi``: the switching functions of the
    observer's ``sgn`` and their first two derivatives, one-sided (the sign
    held at its current value), for locating their zeros inside a step.

    ``cons(z, z0)`` is the consensus error ``H z − b z0`` in the caller's
    layout; ``lead`` the leader's ``[X0, Ẋ0, Ẍ0, X0⃛]`` (leading axis).
    """
    ddv = -(k1 + 1.0) * dvhat - dxi
    return cons(vhat, lead[1]), cons(dvhat, lead[2]), cons(ddv, lead[3])


def observer(vhat: jax.Array, xi: jax.Array, vbar: jax.Array, k1, k2, k3, sign_eps: float = 0.0, signs=None):
    """Eq. (8): ``dv̂/dt = −(k1 + 1) v̂ − ξ``, ``dξ/dt = k2 v̄ + k3 sgn(v̄)``.

    ``v̄`` is Eq. (9), the observer's consensus error
    ``Σ_j A_ij (v̂_i − v̂_j) + b_i (v̂_i − Ẋ0)``. Element-wise, so it serves one
    agent or the stacked team alike.

    ``signs``, if given, holds the sign where it is not NaN (:func:`frozen_sign`).

    Returns:
      ``(dv̂/dt, dξ/dt)``.
    """
    dvhat = -(k1 + 1.0) * vhat - xi
    dxi = k2 * vbar + k3 * frozen_sign(vbar, sign_eps, signs)
    return dvhat, dxi


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObserverState:
    """The observer's state per agent: ``vhat`` (its estimate of ``Ẋ0``) and
    ``xi`` (its integral term, ``ξ(0) = 0``), each ``(n_x, ...)``."""

    vhat: jax.Array
    xi: jax.Array


@dataclasses.dataclass(frozen=True)
class VelocityEstimator(Law):
    """What every distributed estimator of the leader's velocity declares: it
    broadcasts its estimate ``vhat`` (compared with ``Ẋ0``), reads no sensor,
    commands no torque, hands ``v = v̂`` and ``dv = dv̂/dt`` to the controller
    it feeds, starts from ``initial.vhat`` and records it."""

    messages: ClassVar[dict] = {"vhat": 1}
    reads: ClassVar[tuple] = ()
    drives: ClassVar[bool] = False
    provides: ClassVar[tuple] = ("v", "dv")
    initial: ClassVar[tuple] = ("vhat",)
    records: ClassVar[tuple] = ("vhat",)

    def message_values(self, model, gains, inputs, state):
        return {"vhat": state.vhat}


@dataclasses.dataclass(frozen=True)
class DistributedObserver(VelocityEstimator):
    """The distributed velocity observer (8)-(9) (spec section 3), as a law:
    it broadcasts ``v̂``, hands ``v̂`` and ``dv̂/dt`` to the controller it feeds,
    and declares ``v̄ = ē^v̂`` its switching function. Run alone, the plant is
    frozen (the paper's Simulation 1).

    ``sign_eps``: 0 for the exact ``sgn``; > 0 for ``tanh(v̄/ε)`` (static; for
    gradients, never the default)."""

    sign_eps: float = 0.0

    name: ClassVar[str] = "observer"
    label: ClassVar[str] = "observer (8)"
    gain_names: ClassVar[tuple] = ("k1", "k2", "k3")
    default_gains: ClassVar[dict] = {"k1": 2.0, "k2": 8.0, "k3": 5.0}
    unchecked: ClassVar[tuple] = ("vhat", "xi")
    switched: ClassVar[str] = "vhat"

    def init(self, model, gains, given, inputs, shared):
        vhat = given["vhat"]
        return ObserverState(vhat=vhat, xi=jnp.zeros_like(vhat))

    def rates(self, model, gains, inputs, state, shared):
        dvhat, dxi = observer(state.vhat, state.xi, inputs.sums["vhat"], gains.k1, gains.k2, gains.k3,
                              self.sign_eps, inputs.signs)
        return Out(rates=ObserverState(vhat=dvhat, xi=dxi), outputs={"v": state.vhat, "dv": dvhat})

    def switching_rates(self, gains, state, rates):
        return state.vhat, rates.vhat, -(gains.k1 + 1.0) * rates.vhat - rates.xi

    def sign_coefficient(self, gains):
        return -gains.k3

    def smooth(self):
        return self.sign_eps > 0.0
