"""The network: parameters, state, and the vector field as a pipeline of pure
stages (measurement → messages → the network's sums → the law → plant),
for any law (:class:`mrmjax.laws.Law`) on any robot.

Like diffrax's ``ODETerm``, a :class:`Field` is all a rollout knows of what it
integrates: how a :class:`State` is laid out for integration (``to_y`` /
``to_state``), the rates ``rates(y, t, signs) -> (dy, aux)``, the law's
declared switching functions that the located integrators end their steps at,
and the per-agent shape of what ``aux`` reports. A :class:`System` holds a
network's fields in the forms the integrators take;
:func:`mrmjax.solvers._field.system_for` chooses it.

Parameters hold what a rollout does not change (true robots, gains, graph,
leader, damping); state holds what it integrates: the plant's ``q, q̇`` and
the law's own state. Both are pytrees with the agent axis first; only the
robot model and the law are static.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp

from mrmjax._linalg import matvec
from mrmjax.network._minor import Layout, from_minor, to_minor
from mrmjax.laws import Composite, Gains, Inputs, Law, LawError, Out, Shared, field_dict, resolve, with_fields
from mrmjax.robots._base import forward_dynamics
from mrmjax.robots._placed import placed
from mrmjax.robots.team import per_agent

#: The scenario names of the laws (:data:`mrmjax.laws.CONTROLLERS`).
from mrmjax.laws import CONTROLLERS as _CONTROLLERS  # noqa: E402

CONTROLLERS = tuple(_CONTROLLERS)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Everything fixed during a rollout.

    Attributes:
      graph: a :class:`~mrmjax.Graph`, or a :class:`~mrmjax.SwitchingGraph` (the
        rollout and :func:`evaluate` take the graph in force at the time).
      gains: the law's :class:`~mrmjax.laws.Gains`.
      leader: a leader pytree (:class:`mrmjax.Circle`, :class:`mrmjax.LeaderFunction`).
      a_k, a_d: TRUE kinematic (N, n_k) and dynamic (N, n_d) parameters; the
        laws never read them.
      base: (N, n_x) known base offsets of the arms.
      base_rotation: (N, n_x, n_x) known base rotations ``R_i`` of the arms,
        or None (default: the identity, every result bit for bit as
        without it). The task is in one world frame: ``X_i = R_i h(q_i) +
        p_i``, ``J_i = R_i ∂h/∂q``, ``Y_k`` rotated alike
        (:class:`mrmjax.robots.Placed`); the dynamics are the arm's own, so
        ``R_i`` must leave its model's gravity in place
        (:func:`mrmjax.robots.check_rotation`).
      w0, mu0: singularity-robust inverse (spec section 6).
      robot: the robot model, or a :class:`~mrmjax.robots.MixedTeam` (static).
      law: the :class:`~mrmjax.laws.Law` every agent runs (static).
      tau_max: (N, n_q) torque limits: the plant receives
        ``clip(τ, −τ_max, τ_max)`` while the laws keep their commanded ``τ``
        (spec section 10); None (default): no limits.
      sampling: a :class:`~mrmjax.solvers._sampled.Sampling` (``[implementation]
        control_period``): the laws run as a digital controller at a period,
        on sensed values and received messages (spec section 10); None
        (default): the continuous model.
      implementation: ``"auto"`` (a registered fast implementation of the law
        on the robot where one exists, :func:`mrmjax.implementation`),
        ``"generic"`` (always the generic pipeline) or ``"jax_vjp"`` (the fast
        one with JAX's own derivatives, for ``jax.jvp`` through a batch) (static).
    """

    graph: Any
    gains: Gains
    leader: Any
    a_k: jax.Array
    a_d: jax.Array
    base: jax.Array
    w0: jax.Array
    mu0: jax.Array
    robot: Any = dataclasses.field(metadata=dict(static=True))
    law: Law = dataclasses.field(default=None, metadata=dict(static=True))
    tau_max: Any = None
    sampling: Any = None
    implementation: str = dataclasses.field(default="auto", metadata=dict(static=True))
    base_rotation: Any = None

    @property
    def n_agents(self) -> int:
        return self.a_k.shape[-2]

    @property
    def controller(self) -> str:
        """The law's name (:attr:`mrmjax.laws.Law.name`: what a scenario's ``controller`` says)."""
        return self.law.name

    @property
    def sign_eps(self) -> float:
        """The smoothing of the switched law's ``sgn`` (0: exact)."""
        return float(getattr(self.law.estimator if isinstance(self.law, Composite) else self.law, "sign_eps", 0.0))

    def replace(self, **kw) -> "Params":
        """New parameters; ``controller=`` and ``sign_eps=`` (names of the
        paper's laws) build the law as :func:`mrmjax.laws.resolve` does."""
        if "controller" in kw:
            kw["law"] = resolve(kw.pop("controller"), sign_eps=kw.pop("sign_eps", self.sign_eps))
        elif "sign_eps" in kw:  # the switched estimator's smoothing, whatever the law
            kw["law"] = _with_sign_eps(self.law, float(kw.pop("sign_eps")))
        return dataclasses.replace(self, **kw)


def _with_sign_eps(law: Law, eps: float) -> Law:
    """``law`` with its (or its estimator's) ``sign_eps`` set; a law without one
    is a :class:`~mrmjax.laws.LawError`."""
    if isinstance(law, Composite):
        return dataclasses.replace(law, estimator=_with_sign_eps(law.estimator, eps))
    if not any(f.name == "sign_eps" for f in dataclasses.fields(law)):
        raise LawError(f"{law.name} has no sign_eps (no smoothed sgn) to set")
    return dataclasses.replace(law, sign_eps=eps)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Everything a rollout integrates, agent axis first: ``q, qd`` (N, n_q)
    the plant's joints, ``law`` the law's own state (a pytree; its leaves
    (N, ...)). The law's named fields read as attributes
    (``state.vhat``, ``state.ahat_d``) and :meth:`replace` takes them."""

    q: jax.Array
    qd: jax.Array
    law: Any = None

    def __getattr__(self, name):
        if name.startswith("__") or name in ("q", "qd", "law"):
            raise AttributeError(name)
        fields = field_dict(object.__getattribute__(self, "law"))
        if name in fields:
            return fields[name]
        raise AttributeError(f"State has no field {name!r}: q, qd and the law's {', '.join(fields) or '(none)'}")

    @property
    def fields(self) -> dict:
        """``{name: array}``: ``q``, ``qd`` and the law's named fields."""
        return {"q": self.q, "qd": self.qd, **field_dict(self.law)}

    def replace(self, **kw) -> "State":
        own = {k: kw.pop(k) for k in ("q", "qd", "law") if k in kw}
        if kw:
            own["law"] = with_fields(own.get("law", self.law), **kw)
        return dataclasses.replace(self, **own)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Aux:
    """What the vector field computes on the way that a rollout reports:
    the commanded torque ``tau`` (N, n_q; the plant receives it clipped to
    ``Params.tau_max``) and ``w = |det Ĵ|`` (N,) (inf for a law without ``Ĵ``)."""

    tau: jax.Array
    w: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Readings:
    """What a sampled controller reads at a sample in place of what the field
    would compute from the state itself (spec section 10): the sensed
    task-space position ``x`` and velocity ``xdot`` (N, n_x), and ``heard``,
    per message name (:func:`messages`), ``Σ_j A_ij m_ij`` (N, n) over the
    copies ``m_ij`` of agent ``j``'s message that agent ``i`` last received;
    ``leader``: None (the leader's derivatives at the field's time), or
    ``(X0, Ẋ0, ...)`` as each agent has them, each (N, n_x) (a delayed leader)."""

    x: jax.Array
    xdot: jax.Array
    heard: dict
    leader: Any = None


# -- the stages of one evaluation, for any law ---------------------------------------------
def _per(lay: Layout, robot, fn, *trees, rotation=None):
    """``fn(model, *trees)`` for each robot model's agents (component-major
    pytrees, agents on ``lay``'s agent axis; :meth:`Layout.per_agent`); with
    ``rotation`` (component-major ``(n_x, n_x, N[, B])``, :func:`_rotation`)
    the model is seen at its agents' base rotations
    (:class:`mrmjax.robots.Placed`), split with them per group."""
    leaves, tdef = jax.tree.flatten(trees, is_leaf=lambda x: x is None)
    live = [i for i, a in enumerate(leaves) if a is not None]

    def call(model, rot, *arrays):
        full = list(leaves)
        for i, a in zip(live, arrays):
            full[i] = a
        return fn(placed(model, rot), *jax.tree.unflatten(tdef, full))

    if rotation is None:
        return lay.per_agent(robot, lambda m, *a: call(m, None, *a), *(leaves[i] for i in live))
    return lay.per_agent(robot, call, rotation, *(leaves[i] for i in live))


def _rotation(params: Params, lay: Layout):
    """The base rotations laid out against the state, ``(n_x, n_x, N[, B])``, or None."""
    return lay.agent(params.base_rotation)


def _leader(params: Params, lay: Layout, t, order: int, readings: Readings | None):
    """The leader's derivatives ``[X0, Ẋ0, ...]`` to ``order`` against the
    agents (component-major); a delayed leader's per agent from ``readings``."""
    lead = lay.leader(params.leader, t, order)
    out = [lead[i] for i in range(order + 1)]
    if readings is not None and readings.leader is not None:
        for i, a in enumerate(readings.leader):
            out[i] = to_minor(a, False)
    return out


def _sums(params: Params, lay: Layout, values: dict, orders: dict, lead: list, readings: Readings | None) -> dict:
    """The network's sums ``ē^m = Σ_j a_ij (m_i − m_j) + b_i (m_i − m_0)``, one
    per message (``orders``: name -> the leader's derivative it is compared
    with), over the graph in force or, sampled, over the copies received:
    the one implementation of the sums over neighbours
    (:meth:`mrmjax.network._minor.Layout.consensus`)."""
    graph = params.graph
    out = {}
    for name, order in orders.items():
        heard = None if readings is None else to_minor(readings.heard[name], False)
        out[name] = lay.consensus(graph, values[name], lead[order], heard)
    return out


def _sensed(params: Params, lay: Layout, y: State, readings: Readings | None, need: bool):
    """``(X, Ẋ)`` component-major: the measurement with the TRUE kinematics,
    Eqs. (4)-(5), or what a sampled controller sensed; ``(None, None)``
    where the law reads neither."""
    if readings is not None:
        return to_minor(readings.x, False), to_minor(readings.xdot, False)
    if not need:
        return None, None
    a_k, base, rot = lay.agent(params.a_k), lay.agent(params.base), _rotation(params, lay)
    per = lambda fn, *a: _per(lay, params.robot, fn, *a, rotation=rot)
    x = per(lambda r, q, ak: r.forward_kinematics(q, ak), y.q, a_k) + base
    xdot = matvec(per(lambda r, q, ak: r.jacobian(q, ak), y.q, a_k), y.qd)
    return x, xdot


def _shared(params: Params, lay: Layout, law: Law, t, lead: list) -> Shared:
    leader = tuple(lay.at_agents(a) for a in lead[:3]) if law.informed else None
    return Shared(t=t, w0=params.w0, mu0=params.mu0, leader=leader)


def _per_law(lay: Layout, robot, fn, shared: Shared, agents: tuple, *trees, rotation=None):
    """:func:`_per` of ``fn(model, shared, *trees)``: an informed law's leader
    values laid out per agent (``(n_x, *agents)``), so that a mixed team's
    groups each get their own agents' (a delayed leader differs per agent)."""
    if shared.leader is None:
        return _per(lay, robot, lambda m, *a: fn(m, shared, *a), *trees, rotation=rotation)
    leader = tuple(jnp.broadcast_to(a, a.shape[:1] + agents) for a in shared.leader)
    return _per(lay, robot, lambda m, ld, *a: fn(m, dataclasses.replace(shared, leader=ld), *a), leader, *trees,
                rotation=rotation)


def _law_rates(params: Params, law: Law, gains: Gains, y_law, inputs: Inputs, t, lead, readings,
               lay: Layout) -> Out:
    """One law's messages, the network's sums of them, then its rates, for
    every agent (a :class:`~mrmjax.laws.Composite` evaluates its estimator,
    then hands its outputs to its controller, itself)."""
    robot = params.robot
    shared = _shared(params, lay, law, t, lead)
    rot = _rotation(params, lay)
    bare = dataclasses.replace(inputs, sums={}, signs=None)
    values = _per(lay, robot, lambda m, i, s: law.message_values(m, gains, i, s), bare, y_law,
                  rotation=rot) if law.messages else {}
    sums = _sums(params, lay, values, law.messages, lead, readings)
    full = dataclasses.replace(inputs, sums=sums)
    return _per_law(lay, robot, lambda m, sh, i, s: law.rates(m, gains, i, s, sh), shared, inputs.q.shape[1:], full,
                    y_law, rotation=rot)


def leader_order(law: Law) -> int:
    """The leader's derivatives a law's evaluation needs (its messages' orders;
    ``Ẍ0`` for an informed law)."""
    orders = list(law.messages.values()) or [0]
    return max(max(orders), 2 if law.informed else 1)


def network_rates(params: Params, y: State, t: jax.Array, signs=None, readings: Readings | None = None,
                  lay: Layout = Layout()) -> tuple[State, Aux]:
    """The generic pipeline on a component-major state ``y`` (``q`` ``(n_q,
    N)``, or ``(n_q, N, B)`` for a batch: :class:`~mrmjax.network._minor.Layout`):
    measurement, messages, the network's sums, the law of every agent at
    once, plant. ``signs`` is laid out like the switching functions;
    ``readings`` (one team) agent-first, as :class:`Readings` says. ``aux``:
    ``tau`` agent-first (``(N[, B], n_q)``) and ``w`` ``(N[, B])``."""
    law, robot = params.law, params.robot
    lead = _leader(params, lay, t, leader_order(law), readings)
    x, xdot = _sensed(params, lay, y, readings, bool(set(law.reads) & {"X", "Xd"}))
    inputs = Inputs(q=y.q, qd=y.qd, x=x, xd=xdot if "Xd" in law.reads else None, signs=signs)
    out = _law_rates(params, law, params.gains, y.law, inputs, t, lead, readings, lay)
    rates = jax.tree.map(lambda d, s: jnp.broadcast_to(d, s.shape), out.rates, y.law)
    agent_first = lambda a: jnp.moveaxis(a, 0, -1)
    w = jnp.full(lay_agent_shape(y), jnp.inf, y.q.dtype) if out.w is None else out.w
    if not law.drives:  # a pure estimator: the plant is frozen (the paper's Simulation 1)
        zero = jnp.zeros_like(y.q)
        return State(q=zero, qd=zero, law=rates), Aux(agent_first(zero), w)
    tau = out.tau
    qdd = _per(lay, robot, forward_dynamics, y.q, y.qd, saturate(tau, lay.agent(params.tau_max)), lay.agent(params.a_d))
    return State(q=y.qd, qd=qdd, law=rates), Aux(agent_first(tau), w)


def lay_agent_shape(y: State) -> tuple:
    """The agent (and batch) axes of a component-major state."""
    return y.q.shape[1:]


def evaluate_generic(params: Params, state: State, t: jax.Array, signs=None,
                     readings: Readings | None = None) -> tuple[State, Aux]:
    """:func:`mrmjax.evaluate` through the generic pipeline on a
    :class:`State` (agent axis first): :func:`network_rates` on the state
    laid out component-major. ``signs`` agent-first, like the switching
    functions; ``readings``: what a sampled controller reads."""
    s = None if signs is None else to_minor(signs, False)
    dy, aux = network_rates(params, to_minor(state, False), t, s, readings, Layout())
    return from_minor(dy, False), aux


# -- switching functions ------------------------------------------------------------------
def _switched(law: Law) -> Law:
    """The part of a law whose ``sgn`` switches: a composite's estimator."""
    return law.estimator if isinstance(law, Composite) else law


def _switched_state(law: Law, y_law):
    return y_law[0] if isinstance(law, Composite) else y_law


def _switched_gains(law: Law, gains: Gains) -> Gains:
    return law.split(gains)[0] if isinstance(law, Composite) else gains


def switching_minor(params: Params, y: State, dy: State, t, lay: Layout = Layout()):
    """``(σ, σ̇, σ̈)`` component-major: the sums of the law's switched message
    at ``y`` and of its first two derivatives along the rates ``dy``
    (:meth:`mrmjax.laws.Law.switching_rates`), against the leader's."""
    law = params.law
    order = law.messages[law.switched]
    lead = lay.leader(params.leader, t, order + 2)
    m, dm, ddm = law.switching_rates(params.gains, y.law, dy.law)
    cons = lambda z, z0: lay.consensus(params.graph, z, z0)
    return cons(m, lead[order]), cons(dm, lead[order + 1]), cons(ddm, lead[order + 2])


def switching(params: Params, state: State, deriv: State, t: jax.Array):
    """:func:`switching_minor` on agent-first states: ``(σ, σ̇, σ̈)``, each (N, n)."""
    out = switching_minor(params, to_minor(state, False), to_minor(deriv, False), t)
    return tuple(from_minor(a, False) for a in out)


def switching_alone(params: Params, state: State, t: jax.Array, signs=None):
    """:func:`switching` with the switched part's own rates (``signs`` held,
    agent-first): the estimator alone, not the whole field (what the adaptive
    step predicts its switches from)."""
    law = params.law
    part = _switched(law)
    lay = Layout()
    y = to_minor(state, False)
    s = None if signs is None else to_minor(signs, False)
    lead = _leader(params, lay, t, leader_order(part), None)
    need = bool(set(part.reads) & {"X", "Xd"})
    x, xdot = _sensed(params, lay, y, None, need)
    inputs = Inputs(q=y.q, qd=y.qd, x=x, xd=xdot if "Xd" in part.reads else None, signs=s)
    y_part = _switched_state(law, y.law)
    out = _law_rates(params, part, _switched_gains(law, params.gains), y_part, inputs, t, lead, None, lay)
    order = part.messages[part.switched]
    lead3 = lay.leader(params.leader, t, order + 2)
    m, dm, ddm = part.switching_rates(_switched_gains(law, params.gains), y_part, out.rates)
    cons = lambda z, z0: lay.consensus(params.graph, z, z0)
    res = cons(m, lead3[order]), cons(dm, lead3[order + 1]), cons(ddm, lead3[order + 2])
    return tuple(from_minor(a, False) for a in res)


def switching_gain(params: Params, state: State) -> jax.Array:
    """``∂σ̈/∂sgn``, ``(n, n)`` over the agent-first switching functions
    flattened row-major: the network's sum of the law's
    :meth:`~mrmjax.laws.Law.sign_coefficient` times the signs (``σ̈`` is
    affine in the signs held, so this is exact)."""
    law = params.law
    coef = law.sign_coefficient(params.gains)
    shape = law.switching_rates(params.gains, state.law, state.law)[0].shape  # (N, n), agent-first
    n = shape[0] * shape[1]
    cons = lambda z: Layout().consensus(params.graph, z, jnp.zeros(shape[1:], z.dtype))
    lin = lambda u: from_minor(cons(to_minor(coef * u.reshape(shape), False)), False).reshape(n)
    return jax.jacfwd(lin)(jnp.zeros(n, jnp.result_type(coef)))


# -- measurement, messages, records --------------------------------------------------------
def measure(params: Params, state: State) -> tuple[jax.Array, jax.Array]:
    """Task-space position and velocity with the TRUE kinematics, Eqs. (4)-(5),
    in the world frame (``X = R h + p``, ``Ẋ = R J q̇``)."""
    rot = params.base_rotation
    if rot is None:
        x = per_agent(params.robot, lambda r, q, ak: r.forward_kinematics(q, ak), state.q, params.a_k)
        j = per_agent(params.robot, lambda r, q, ak: r.jacobian(q, ak), state.q, params.a_k)
    else:
        x = per_agent(params.robot, lambda r, q, ak, rt: placed(r, rt).forward_kinematics(q, ak), state.q,
                      params.a_k, rot)
        j = per_agent(params.robot, lambda r, q, ak, rt: placed(r, rt).jacobian(q, ak), state.q, params.a_k, rot)
    x = x + params.base
    return x, jnp.einsum("nij,nj->ni", j, state.qd)


def messages(params: Params, state: State, x: jax.Array, xdot: jax.Array) -> dict:
    """What each agent broadcasts at a sample (spec section 10), ``{name: (N,
    n)}``: the values its neighbours' laws use in their sums over ``j``
    (:attr:`mrmjax.laws.Law.messages`). ``state`` holds the sensed ``q, q̇``;
    ``x, xdot`` are the sensed ``X, Ẋ``."""
    lay = Layout()
    y = to_minor(state, False)
    inputs = Inputs(q=y.q, qd=y.qd, x=to_minor(x, False), xd=to_minor(xdot, False))

    def values(law, gains, y_law):
        if not law.messages:
            return {}
        return _per(lay, params.robot, lambda m, i, s: law.message_values(m, gains, i, s), inputs, y_law,
                    rotation=_rotation(params, lay))

    return from_minor(values(params.law, params.gains, y.law), False)


def records(params: Params, state: State, t: jax.Array, tau: jax.Array) -> dict:
    """The ``.npz`` fields of a record with the commanded torque ``tau``:
    leader ``X0, Xd0``; per agent ``X, q, qd, tau``, the law's recorded
    fields (:attr:`mrmjax.laws.Law.records`: ``vhat``, ``ahat_d``, ``ahat_k``
    for the paper's), and with torque limits ``tau_applied`` (what the plant receives)."""
    lead = params.leader.derivatives(t, 1)
    x, _ = measure(params, state)
    fields = field_dict(state.law)
    out = dict(X0=lead[0], Xd0=lead[1], X=x, q=state.q, qd=state.qd, tau=tau,
               **{k: fields[k] for k in params.law.records})
    if params.tau_max is not None:
        out["tau_applied"] = saturate(tau, params.tau_max)
    return out


# -- the plant -----------------------------------------------------------------------------
def saturate(tau: jax.Array, tau_max) -> jax.Array:
    """What the plant receives, ``clip(τ, −τ_max, τ_max)`` per joint (spec
    section 10); ``tau_max = None``: ``τ`` itself (no limits)."""
    return tau if tau_max is None else jnp.clip(tau, -tau_max, tau_max)


# -- fields --------------------------------------------------------------------------------
class Field(Protocol):
    """The vector field of one network (or a batch of them) in one layout ``y``."""

    def to_y(self, state: State) -> Any:
        """The integrated representation of ``state``."""

    def to_state(self, y: Any, like: State) -> State:
        """The :class:`~mrmjax.State` of ``y``."""

    def rates(self, y: Any, t: jax.Array, signs=None) -> tuple[Any, Aux]:
        """``(dy/dt, aux)``; ``signs`` (shaped like the switching functions)
        holds the law's ``sgn`` where it is not NaN. (A :class:`StateField`
        also takes ``readings``, what a sampled controller reads: :class:`Readings`.)"""

    def switching(self, y: Any, dy: Any, t: jax.Array):
        """``(σ, σ̇, σ̈)``: the law's switching functions at ``y`` and their
        one-sided derivatives along the rates ``dy``."""

    def switching_alone(self, y: Any, t: jax.Array, signs=None):
        """:meth:`switching` with the switched part's own rates (``signs``
        held): the estimator alone, not the whole field."""

    def switching_gain(self, y: Any) -> jax.Array:
        """``∂σ̈/∂sgn``, ``(n, n)`` over the flattened switching functions."""

    def per_member(self, tree) -> jax.Array:
        """The minimum of a tree shaped like the switching functions per
        trajectory: a scalar, or ``(B,)`` for a batch."""

    def agent_shape(self, y: Any) -> tuple:
        """The shape of ``aux.w``: ``(N,)``, or ``(N, B)`` batch minor."""

    def error_part(self, y: Any) -> Any:
        """The part of ``y`` that an adaptive error test controls (all but the
        law's :attr:`~mrmjax.laws.Law.unchecked` fields, spec section 7)."""

    #: Whether an adaptive step traces its stages apart (else in a loop).
    unroll: bool
    #: Whether a fixed (RK4) step traces its stages apart (else in a loop).
    unroll_rk4: bool


def _error_part(law: Law, y: State) -> State:
    return y.replace(**{k: None for k in law.unchecked})


@dataclasses.dataclass(frozen=True)
class StateField:
    """A :class:`Field` on the :class:`~mrmjax.State` itself.

    ``evaluate(params, state, t, signs) -> (dstate, aux)`` is the vector field
    (default: the generic pipeline :func:`evaluate_generic`); the switching
    functions are the law's (robot-independent). ``unroll``: whether an
    adaptive step traces its stages apart (False: in a loop, one copy of an
    expensive field in the compiled program); one team's fixed steps always
    loop (``unroll_rk4``)."""

    params: Params
    evaluate: Callable = evaluate_generic
    unroll: bool = True
    unroll_rk4 = False  # not a field: one team's fixed steps always loop

    def to_y(self, state):
        return state

    def to_state(self, y, like):
        return y

    def rates(self, y, t, signs=None, readings=None):
        if readings is None:
            return self.evaluate(self.params, y, t, signs)
        return self.evaluate(self.params, y, t, signs, readings)

    def switching(self, y, dy, t):
        return switching(self.params, y, dy, t)

    def switching_alone(self, y, t, signs=None):
        return switching_alone(self.params, y, t, signs)

    def switching_gain(self, y):
        return switching_gain(self.params, y)

    def per_member(self, tree):
        return jnp.min(jnp.stack([jnp.min(a) for a in jax.tree.leaves(tree)]))

    def agent_shape(self, y):
        return y.q.shape[:-1]

    def error_part(self, y):
        return _error_part(self.params.law, y)


@dataclasses.dataclass(frozen=True)
class MinorField:
    """The generic pipeline's fixed-step :class:`Field`, component-major
    (:func:`network_rates`, :mod:`mrmjax.network._minor`): one team's leaves
    ``(*c, N)``, or with ``batch`` a batch of ``B`` teams' ``(*c, N, B)``
    (every ``params`` leaf with a leading batch axis if ``batch_params``)."""

    params: Params
    batch: bool = False
    batch_params: bool = False

    @property
    def layout(self) -> Layout:
        return Layout(self.batch, self.batch_params)

    @property
    def unroll_rk4(self) -> bool:
        # A batch's RK4 stages apart: they fuse across the batch; one team's
        # in a loop (benchmarks/RESULTS.md, "RK4's stages in a loop").
        return self.batch

    def to_y(self, state):
        return to_minor(state, self.batch)

    def to_state(self, y, like):
        return from_minor(y, self.batch)

    def rates(self, y, t, signs=None):
        return network_rates(self.params, y, t, signs, None, self.layout)

    def switching(self, y, dy, t):
        return switching_minor(self.params, y, dy, t, self.layout)

    def per_member(self, tree):
        if not self.batch:
            return jnp.min(jnp.stack([jnp.min(a) for a in jax.tree.leaves(tree)]))
        per = lambda a: jnp.min(a.reshape(-1, a.shape[-1]), axis=0)
        return jnp.min(jnp.stack([per(a) for a in jax.tree.leaves(tree)]), axis=0)

    def agent_shape(self, y):
        return y.q.shape[1:]


@dataclasses.dataclass(frozen=True)
class System:
    """One network's field in the forms the integrators take.

    Attributes:
      state: the :class:`Field` on the :class:`~mrmjax.State` (the adaptive
        integrator's, whose power iteration and error norm are defined on the
        State's leaves; :func:`evaluate`; what a sample records).
      fixed: the :class:`Field` fixed-step integration runs on (its fastest
        layout; ``state`` where there is no other).
      batched: ``batched(batch_params) -> Field`` on a batch of networks with
        the batch as the MINOR axis of every array, or None: a batch is then
        ``vmap`` of one rollout.
    """

    state: Field
    fixed: Field
    batched: Callable[[bool], Field] | None = None


# -- the initial state ---------------------------------------------------------------------
def initial_state(params: Params, q, qd, vhat=None, ahat_k=None, ahat_d=None, t0: float = 0.0, **given) -> State:
    """The state at ``t0`` from the sensed start ``q, q̇`` and the initial
    values the law asks for (:attr:`mrmjax.laws.Law.initial`: ``vhat``,
    ``ahat_k``, ``ahat_d`` for the paper's laws, by keyword or in that order);
    each law builds the rest (the paper's: ``ξ(0) = 0``, ``z(0) = X(0)``,
    ``W(0) = 0``, ``q̇_mr(0) = Ĵ⁻¹ (v̂ − k5 Σ_j a_ij (X_i − X_j))``, spec
    section 5). A value the law does not use is ignored."""
    dtype = jnp.asarray(params.a_k).dtype
    values = {k: v for k, v in dict(vhat=vhat, ahat_k=ahat_k, ahat_d=ahat_d, **given).items() if v is not None}
    missing = [k for k in params.law.initial if k not in values]
    if missing:
        raise LawError(f"initial.{missing[0]} is missing: {params.law.name} starts from "
                       f"{', '.join(params.law.initial)} (one row per agent)")
    values = {k: jnp.asarray(values[k], dtype) for k in params.law.initial}
    q, qd = jnp.asarray(q, dtype), jnp.asarray(qd, dtype)
    # Without the implementation settings, which it does not read: one compilation for every implementation.
    return _initial(params.replace(sampling=None, tau_max=None), q, qd, values, jnp.asarray(t0, dtype))


@jax.jit
def _initial(params: Params, q, qd, given: dict, t0) -> State:
    """:func:`initial_state`, jitted (eager evaluation compiles every
    primitive of a general robot model apart: 10 s for a serial arm's first
    scenario). A composite starts its estimator first, and hands its outputs
    at the start to the controller's ``init``."""
    lay = Layout()
    params = params.replace(graph=params.graph.active(t0))
    y = State(q=to_minor(q, False), qd=to_minor(qd, False))
    x, xdot = _sensed(params, lay, y, None, True)
    lead = _leader(params, lay, t0, 2, None)
    sensed_sums = _sums(params, lay, {"X": x, "Xd": xdot}, {"X": 0, "Xd": 1}, lead, None)
    given = to_minor(given, False)

    def start(law, gains, upstream):
        shared = _shared(params, lay, law, t0, lead)
        if isinstance(law, Composite):
            ge, gc = law.split(gains)
            se = start(law.estimator, ge, {})
            inputs = Inputs(q=y.q, qd=y.qd, x=x, xd=xdot if "Xd" in law.estimator.reads else None)
            oe = _law_rates(params, law.estimator, ge, se, inputs, t0, lead, None, lay)
            return (se, start(law.controller, gc, oe.outputs))
        inputs = Inputs(q=y.q, qd=y.qd, x=x, xd=xdot, sums=sensed_sums, upstream=upstream)
        mine = {k: given[k] for k in law.initial}
        return _per_law(lay, params.robot, lambda m, sh, i, g_: law.init(m, gains, g_, i, sh), shared, y.q.shape[1:],
                        inputs, mine, rotation=_rotation(params, lay))

    s = start(params.law, params.gains, {})
    return from_minor(State(q=y.q, qd=y.qd, law=s), False)
