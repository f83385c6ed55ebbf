"""The ``sign_estimator`` baseline (spec section 12): the first-order
sliding-mode estimator of the leader's velocity (Mei, Ren & Ma 2011; Cao &
Ren 2012), in place of the paper's observer (8):

``dv̂_i/dt = −β sgn(Σ_j a_ij (v̂_i − v̂_j) + b_i (v̂_i − Ẋ0))``, ``β > sup ‖Ẍ0‖_∞``.

Finite time. With ``e = v̂ − 1⊗Ẋ0`` per task component ``c`` (``e_c`` stacked
over agents), ``σ_c = H e_c`` is the sum above and ``ė_c = −β sgn(σ_c) − 1 Ẍ0_c``.
``V_c = ½ e_cᵀ H e_c`` gives ``V̇_c = −β ‖σ_c‖₁ − Ẍ0_c Σ_i σ_ci ≤ −(β − γ_c) ‖σ_c‖₂``
(``γ_c = sup |Ẍ0_c|``; also for Filippov solutions, ``σᵀ SGN(σ) = ‖σ‖₁``), and
``‖σ_c‖₂² = e_cᵀ H² e_c ≥ 2 λmin(H) V_c``, so ``d√V_c/dt ≤ −(β − γ_c) √(λmin(H)/2)``:
``e_c = 0`` from ``T_c ≤ √(e_c(0)ᵀ H e_c(0) / λmin(H)) / (β − γ_c)`` on, for a
connected undirected graph with a leader link (H symmetric positive definite).

Its ``dv̂/dt`` is discontinuous and the switching function ``σ`` has relative
degree 1 (``σ̇`` depends on the sign), while the integrators' located switches
assume relative degree 2 (``σ̈`` affine in the signs, the observer (8)): it
declares no switched message (the adaptive integrator samples the sign) and
leaves ``vhat`` out of the error test. A controller fed by it sees ``q̈_r``
and ``τ`` jump at its switches: the reason the paper built a second-order observer.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax

from mrmjax.laws._base import Out
from mrmjax.laws.observer import VelocityEstimator, sign


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SignEstimatorState:
    """Per agent: ``vhat`` ``(n_x, ...)``, the estimate of ``Ẋ0``."""

    vhat: jax.Array


@dataclasses.dataclass(frozen=True)
class SignEstimator(VelocityEstimator):
    """The first-order sliding-mode estimator: it broadcasts ``v̂`` (compared
    with ``Ẋ0``) and hands ``v = v̂``, ``dv = dv̂/dt`` to the controller it feeds.

    ``sign_eps``: 0 for the exact ``sgn``; > 0 for ``tanh(σ/ε)`` (static; for
    gradients, never the default)."""

    sign_eps: float = 0.0

    name: ClassVar[str] = "sign_estimator"
    label: ClassVar[str] = "sign estimator (Cao & Ren 2012)"
    gain_names: ClassVar[tuple] = ("beta",)
    default_gains: ClassVar[dict] = {"beta": 2.0}
    unchecked: ClassVar[tuple] = ("vhat",)
    switched: ClassVar[None] = None  # relative degree 1: no located switches (module docstring)

    def init(self, model, gains, given, inputs, shared):
        return SignEstimatorState(vhat=given["vhat"])

    def rates(self, model, gains, inputs, state, shared):
        dvhat = -gains.beta * sign(inputs.sums["vhat"], self.sign_eps)
        return Out(rates=SignEstimatorState(vhat=dvhat), outputs={"v": state.vhat, "dv": dvhat})

    def smooth(self):
        return self.sign_eps > 0.0
