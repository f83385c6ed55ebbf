"""The paper's network field as it was written before the law protocol
(mrmjax at 4277878, ``mrmjax/network/_system.py::rates_minor``), kept as a test
oracle: the observer (8) and controllers (29) and (43) wired by hand, one
``if`` per controller, on component-major arrays. tests/test_laws.py checks
the protocol's pipeline against it. Only its imports and its state container
changed (a namespace of the fields in place of the old union State)."""

import types

import jax
import jax.numpy as jnp

from mrmjax._linalg import manipulability, matvec
from mrmjax.network._minor import Layout, to_minor
from mrmjax.network._system import saturate
from mrmjax.laws.filtered import filtered_velocity_law
from mrmjax.laws.measured import measured_velocity_law
from mrmjax.laws.observer import observer
from mrmjax.robots._base import forward_dynamics


class _Fields(types.SimpleNamespace):
    def replace(self, **kw):
        return _Fields(**{**vars(self), **kw})


def rates_minor(params, y, t, signs=None, readings=None, lay=Layout()):
    """The generic pipeline on a component-major state ``y`` (``q`` ``(n_q,
    N)``, or ``(n_q, N, B)`` for a batch: :class:`~mrmjax.network._minor.Layout`):
    measurement, observer, the laws of every agent at once, plant. ``signs``
    is laid out like ``y.vhat``; ``readings`` (one team) agent-first, as
    :class:`Readings` says. ``aux``: ``tau`` agent-first (``(N[, B], n_q)``)
    and ``w`` ``(N[, B])``."""
    robot, g, graph = params.robot, params.gains, params.graph
    lead = lay.leader(params.leader, t, 1)
    x0, xd0 = lead[0], lead[1]
    if readings is not None and readings.leader is not None:
        x0, xd0 = (to_minor(a, False) for a in readings.leader)
    if readings is None:
        cons = lambda name, z, z0: lay.consensus(graph, z, z0)
    else:
        cons = lambda name, z, z0: lay.consensus(graph, z, z0, to_minor(readings.heard[name], False))
    per = lambda fn, *a: lay.per_agent(robot, fn, *a)
    a_k, a_d, base = lay.agent(params.a_k), lay.agent(params.a_d), lay.agent(params.base)
    w0, mu0 = params.w0, params.mu0

    # Observer (8)-(9).
    vbar = cons("vhat", y.vhat, xd0)
    dvhat, dxi = observer(y.vhat, y.xi, vbar, g.k1, g.k2, g.k3, params.sign_eps, signs)

    zeros = _Fields(**{k: jnp.zeros_like(v) for k, v in vars(y).items()})
    agent_first = lambda a: jnp.moveaxis(a, 0, -1)
    if params.controller == "observer":
        w = per(lambda r, q, ak: manipulability(r.jacobian(q, ak)), y.q, y.ahat_k)
        return zeros.replace(vhat=dvhat, xi=dxi), (agent_first(jnp.zeros_like(y.q)), w)

    if readings is None:  # Eqs. (4)-(5) with the true kinematics
        x = per(lambda r, q, ak: r.forward_kinematics(q, ak), y.q, a_k) + base
        xdot = matvec(per(lambda r, q, ak: r.jacobian(q, ak), y.q, a_k), y.qd)
    else:
        x, xdot = to_minor(readings.x, False), to_minor(readings.xdot, False)
    e = cons("X", x, x0)
    if params.controller == "c29":
        de = cons("Xd", xdot, xd0)
        law = lambda r, *a: measured_velocity_law(r, g, w0, mu0, *a)
        tau, dak, dad, w = per(law, y.q, y.qd, y.vhat, dvhat, y.ahat_k, y.ahat_d, e, de, xdot)
        extra = {}
    elif params.controller == "c43":
        jhat = per(lambda r, q, ak: r.jacobian(q, ak), y.q, y.ahat_k)
        e_hat_dot = cons("Xhatd", matvec(jhat, y.qd), xd0)
        law = lambda r, *a: filtered_velocity_law(r, g, w0, mu0, *a)
        tau, dak, dad, dz, dw, qdd_mr, w = per(law, y.q, y.qd, x, y.vhat, dvhat, y.ahat_k, y.ahat_d, y.z, y.W,
                                               y.qd_mr, e, e_hat_dot)
        extra = dict(z=dz, W=dw, qd_mr=qdd_mr)
    else:
        raise ValueError(params.controller)

    qdd = per(forward_dynamics, y.q, y.qd, saturate(tau, lay.agent(params.tau_max)), a_d)
    deriv = zeros.replace(q=y.qd, qd=qdd, vhat=dvhat, xi=dxi, ahat_d=jnp.broadcast_to(dad, y.ahat_d.shape),
                          ahat_k=jnp.broadcast_to(dak, y.ahat_k.shape), **extra)
    return deriv, (agent_first(tau), w)
