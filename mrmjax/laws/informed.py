"""The ``informed29`` baseline (spec section 12): controller (26)-(30) with the
leader's velocity given to every agent instead of estimated through the
network, ``v̂_i ≡ Ẋ0(t)``, ``dv̂_i/dt ≡ Ẍ0(t)``.

:class:`LeaderVelocity` is the estimator that is no estimator: it has no
state and no message, declares itself ``informed`` (every agent receives
the leader's ``X0, Ẋ0, Ẍ0``, as in the paper's references [26]-[27]) and
hands ``v = Ẋ0``, ``dv = Ẍ0`` to the controller it feeds. Composed with the
paper's :class:`~mrmjax.laws.measured.MeasuredVelocity` it is the baseline,
whose gains are exactly (29)'s, ``k4, alpha, gamma1, gamma2``: the gap to
(8)+(29) is the price of estimating ``Ẋ0`` through the network.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from mrmjax.laws._base import Composite, Law, Out
from mrmjax.laws.measured import MeasuredVelocity


@dataclasses.dataclass(frozen=True)
class LeaderVelocity(Law):
    """An informed estimator without state: ``v = Ẋ0(t)``, ``dv = Ẍ0(t)`` for
    every agent (its state is the empty dict, so it adds nothing to the
    integrated state, the records or the messages)."""

    name: ClassVar[str] = "leader_velocity"
    label: ClassVar[str] = "the leader's velocity known to all"
    reads: ClassVar[tuple] = ()
    informed: ClassVar[bool] = True
    drives: ClassVar[bool] = False
    provides: ClassVar[tuple] = ("v", "dv")

    def init(self, model, gains, given, inputs, shared):
        return {}

    def rates(self, model, gains, inputs, state, shared):
        _, xd0, xdd0 = shared.leader
        shape = xd0.shape[:1] + inputs.q.shape[1:]  # (n_x, N[, B]): one copy per agent
        return Out(rates={}, outputs={"v": jnp.broadcast_to(xd0, shape), "dv": jnp.broadcast_to(xdd0, shape)})


def informed29() -> Composite:
    """The ``informed29`` baseline: :class:`LeaderVelocity` feeding (26)-(30)."""
    return Composite(LeaderVelocity(), MeasuredVelocity(), alias="informed29")
