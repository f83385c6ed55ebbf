"""What a distributed law is (spec section 12), and how two compose.

A law is a frozen dataclass (its options static, like an equinox module's
non-array fields) with a few class attributes that declare what it needs,
and pure methods that the network calls for one group of agents of one robot
model at a time. The network, the integrators, sampling, sweeps and the tuner
know a law only through this page: a new law is a new subclass of
:class:`Law`, in any file, and nothing else is edited (docs/laws.md).

Arrays
------
Every per-agent array a law sees is laid out **components first, agents
(and a batch) last**: ``q`` is ``(n_q, N)`` for one team and ``(n_q, N, B)``
for a batch of teams, a law state leaf of one agent's shape ``(n,)`` is
``(n, N[, B])``. Written with element-wise operations and the helpers of
:mod:`mrmjax.laws` (``matvec``, ``tmatvec``, ``sr_solve``), one agent's
formula serves the whole team and the batch at once; the robot model's
methods take the same layout. Gains are scalars (``()``, or ``(B,)`` with one
network per batch member), broadcast against the trailing axes.

What the network hands a law (:class:`Inputs`)
----------------------------------------------
Its agents' sensed ``q, q̇, X`` (and ``Ẋ`` if it declares ``reads`` ``"Xd"``),
for every message name ``m`` it broadcasts the sum
``ē_i^m = Σ_j a_ij (m_i − m_j) + b_i (m_i − m_0)`` over the graph in force
(continuous) or over the copies received (sampled, delayed, lost: spec
section 10), the outputs of the estimator that feeds it, and, if it is
``informed``, the leader's ``X0, Ẋ0, Ẍ0`` (:class:`Shared`). It never sees the
true robot parameters.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Mapping

import jax
import jax.numpy as jnp


class LawError(ValueError):
    """A law that cannot be used as given (a missing gain, a bad class, ...)."""


@jax.tree_util.register_pytree_node_class
class Gains(Mapping):
    """A law's gains: named scalar array leaves, read as ``gains.k4`` or
    ``gains["k4"]``. A pytree, so ``grad`` reaches every gain; its names are
    static (two laws' gains differ in structure, not only in values)."""

    __slots__ = ("_values",)

    def __init__(self, values: Mapping | None = None, **kw):
        object.__setattr__(self, "_values", dict(sorted({**(values or {}), **kw}.items())))

    def __getattr__(self, name):
        try:
            return object.__getattribute__(self, "_values")[name]
        except KeyError:
            raise AttributeError(f"no gain {name!r}; the gains are {', '.join(self._values) or '(none)'}") from None

    def __setattr__(self, name, value):
        raise dataclasses.FrozenInstanceError(f"Gains are immutable; use gains.replace({name}=...)")

    def __getitem__(self, name):
        return self._values[name]

    def __reduce__(self):  # copy, deepcopy and pickle rebuild it through __init__
        return (Gains, (self._values,))

    def __iter__(self):
        return iter(self._values)

    def __len__(self):
        return len(self._values)

    def __repr__(self):
        return "Gains(" + ", ".join(f"{k}={v!r}" for k, v in self._values.items()) + ")"

    def replace(self, **kw) -> "Gains":
        """New gains; values take the dtype of the ones they replace (a Python
        float would otherwise be weakly typed and recompile a jitted rollout)."""
        unknown = sorted(set(kw) - set(self._values))
        if unknown:
            raise LawError(f"unknown gain {unknown[0]!r}; the gains are {', '.join(self._values)}")
        kw = {k: jnp.asarray(v, dtype=jnp.result_type(self._values[k])) for k, v in kw.items()}
        return Gains({**self._values, **kw})

    def tree_flatten(self):
        return tuple(self._values.values()), tuple(self._values)

    @classmethod
    def tree_unflatten(cls, names, leaves):
        out = object.__new__(cls)
        object.__setattr__(out, "_values", dict(zip(names, leaves)))
        return out


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Inputs:
    """Per-agent inputs of one evaluation (components first, agents last).

    Attributes:
      q, qd, x: the sensed joint angles, rates and task-space position.
      xd: the sensed task-space velocity ``Ẋ`` (None unless the law reads ``"Xd"``).
      sums: ``{message: ē^m}``, the network's sum of each message the law broadcasts.
      upstream: ``{name: value}``, the outputs of the estimator feeding a controller.
      signs: the held signs of the law's switching function (NaN: evaluate), or None.
    """

    q: jax.Array
    qd: jax.Array
    x: jax.Array
    xd: Any = None
    sums: dict = dataclasses.field(default_factory=dict)
    upstream: dict = dataclasses.field(default_factory=dict)
    signs: Any = None


@dataclasses.dataclass(frozen=True)
class Shared:
    """What every agent of the evaluation shares: the time ``t``, the
    singularity-robust inverse's ``w0, mu0`` (spec section 6), and the
    leader's ``X0, Ẋ0, Ẍ0`` laid out against the agents (None unless the law
    is ``informed``)."""

    t: Any
    w0: Any
    mu0: Any
    leader: Any = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Out:
    """What one evaluation of a law returns, per agent.

    Attributes:
      rates: ``ds/dt``, shaped like the law's state.
      tau: the commanded torque ``(n_q, ...)``, or None (a pure estimator).
      outputs: ``{name: value}`` handed to the controller an estimator feeds.
      w: ``|det Ĵ|`` per agent (the singularity-robust inverse's measure), or None.
    """

    rates: Any
    tau: Any = None
    outputs: dict = dataclasses.field(default_factory=dict)
    w: Any = None


@dataclasses.dataclass(frozen=True)
class Law:
    """The base of every distributed law (spec section 12).

    Class attributes (declarations the network reads):
      name: how scenarios and reports call it.
      label: how figures and reports title it.
      gain_names: its gains, in the order reports list them.
      default_gains: values for gains a scenario may omit (``{}``: every gain required).
      messages: ``{name: order}``, what each agent broadcasts, each compared
        with the leader's derivative of that order (0: ``X0``, 1: ``Ẋ0``).
      reads: the sensed signals it uses, of ``"q", "qd", "X", "Xd"`` (``"Xd"``:
        it measures task velocity; noise on an unread signal is refused).
      informed: every agent is given the leader's ``X0, Ẋ0, Ẍ0``.
      drives: it commands a torque (False: a pure estimator; run alone, the
        plant is frozen, as in the paper's Simulation 1).
      provides: for an estimator, the outputs it hands a controller
        (``"v"``: the leader-velocity estimate, ``"dv"``: its derivative).
      needs: for a controller, the estimator outputs it reads.
      initial: the initial values a scenario gives (``[initial]`` keys).
      records: the state fields saved with every record.
      unchecked: state fields an adaptive error test leaves out (those driven
        by a discontinuous sign, spec section 7).
      switched: the message whose sum is the argument of the law's ``sgn``
        (so the integrators can locate its switches), or None.
      exact_filters: :meth:`sampled_update` has an exact step of linear filters.
    """

    name: ClassVar[str] = "law"
    label: ClassVar[str] = "a law"
    gain_names: ClassVar[tuple] = ()
    default_gains: ClassVar[dict] = {}
    messages: ClassVar[dict] = {}
    reads: ClassVar[tuple] = ("q", "qd", "X")
    informed: ClassVar[bool] = False
    drives: ClassVar[bool] = True
    provides: ClassVar[tuple] = ()
    needs: ClassVar[tuple] = ()
    initial: ClassVar[tuple] = ()
    records: ClassVar[tuple] = ()
    unchecked: ClassVar[tuple] = ()
    switched: ClassVar[str | None] = None
    exact_filters: ClassVar[bool] = False

    # -- what a law defines -------------------------------------------------------
    def init(self, model, gains: Gains, given: dict, inputs: Inputs, shared: Shared):
        """The state at the start from the values a scenario gives (``given``,
        per agent, the names in :attr:`initial`) and the sensed start
        (``inputs``: ``sums`` holds the network sums of the sensed positions
        ``"X"`` and velocities ``"Xd"`` at the start, ``upstream`` the
        outputs of the estimator feeding it there)."""
        raise NotImplementedError

    def message_values(self, model, gains: Gains, inputs: Inputs, state) -> dict:
        """``{name: value}`` of every message in :attr:`messages`, from the
        sensed signals and the law's own state (``inputs.sums`` is empty)."""
        return {}

    def rates(self, model, gains: Gains, inputs: Inputs, state, shared: Shared) -> Out:
        """``ds/dt``, the torque, the outputs and ``w`` (:class:`Out`)."""
        raise NotImplementedError

    # -- optional -------------------------------------------------------------------
    def switching_rates(self, gains: Gains, state, rates):
        """``(m, dm/dt, d²m/dt²)``: the :attr:`switched` message from the law's
        own state, and its derivatives along ``rates``, one-sided (the signs
        held); element-wise, no robot model. The network sums them into the
        switching functions and their derivatives."""
        raise NotImplementedError

    def sign_coefficient(self, gains: Gains):
        """``∂(d²m_i/dt²)/∂sgn_i`` of the :attr:`switched` message, a scalar
        (the same for every component): the second derivative is affine in
        the signs held."""
        raise NotImplementedError

    def smooth(self) -> bool:
        """Whether its ``sgn`` is smoothed (then there are no switches to locate)."""
        return False

    def sampled_update(self, gains: Gains, state, rates, h, exact: bool = False):
        """The state one sample of length ``h`` later (spec section 10):
        forward Euler, ``s + h ds/dt``; ``exact``: linear filters advanced by
        their exact step where the law has them."""
        return jax.tree.map(lambda s, d: s + h * d, state, rates)

    def gains(self, values: Mapping, dtype=jnp.float64) -> Gains:
        """Its :class:`Gains` from ``values`` (its defaults for the rest);
        unknown or missing names are a :class:`LawError` that lists them."""
        check_gains(self, values)
        merged = {**self.default_gains, **dict(values)}
        return Gains({k: jnp.asarray(merged[k], dtype) for k in self.gain_names})

    @property
    def locates(self) -> bool:
        """Whether the integrators can locate its switches."""
        return self.switched is not None and not self.smooth()


def check_gains(law: Law, values: Mapping) -> None:
    """A :class:`LawError` for a gain ``law`` does not have, or one it needs
    that ``values`` and its defaults lack."""
    known = ", ".join(law.gain_names) or "(none)"
    unknown = [k for k in values if k not in law.gain_names]
    if unknown:
        raise LawError(f"unknown key 'gains.{unknown[0]}': {law.name} has no gain {unknown[0]!r}; its gains are {known}")
    missing = [k for k in law.gain_names if k not in values and k not in law.default_gains]
    if missing:
        raise LawError(f"gains.{missing[0]} is missing: {law.name} needs every one of {known}")


def _merged(a: dict, b: dict, what: str, names: tuple) -> dict:
    clash = sorted(set(a) & set(b))
    if clash:
        raise LawError(f"{names[0]} and {names[1]} both declare the {what} {clash[0]!r}; rename one")
    return {**a, **b}


@dataclasses.dataclass(frozen=True)
class Composite(Law):
    """An estimator feeding a controller (spec section 12): the paper's systems
    are the observer (8) feeding (29)-(30) or (40)-(44). The estimator's rates
    are evaluated first and its outputs handed to the controller; the state
    is ``(estimator state, controller state)``; gains, messages, records and
    declarations are the union of the two (names may not clash)."""

    estimator: Law
    controller: Law
    alias: str = ""

    def __post_init__(self):
        est, ctl = self.estimator, self.controller
        names = (est.name, ctl.name)
        if est.drives:
            raise LawError(f"{est.name} commands a torque: an estimator feeding {ctl.name} must not")
        missing = [k for k in ctl.needs if k not in est.provides]
        if missing:
            raise LawError(f"{ctl.name} needs the estimator output {missing[0]!r}, which {est.name} does not provide "
                           f"(it provides {', '.join(est.provides) or 'nothing'})")
        for what in ("gain", "message", "record", "initial value"):
            attr = {"gain": "gain_names", "message": "messages", "record": "records", "initial value": "initial"}[what]
            _merged(dict.fromkeys(getattr(est, attr)), dict.fromkeys(getattr(ctl, attr)), what, names)

    # Declarations: the union of the parts'.
    @property
    def name(self):
        return self.alias or f"{self.estimator.name}+{self.controller.name}"

    @property
    def label(self):
        return f"{self.controller.label} with {self.estimator.label}"

    @property
    def gain_names(self):
        return self.estimator.gain_names + self.controller.gain_names

    @property
    def default_gains(self):
        return {**self.estimator.default_gains, **self.controller.default_gains}

    @property
    def messages(self):
        return {**self.estimator.messages, **self.controller.messages}

    @property
    def reads(self):
        return tuple(dict.fromkeys(self.estimator.reads + self.controller.reads))

    @property
    def informed(self):
        return self.estimator.informed or self.controller.informed

    @property
    def drives(self):
        return self.controller.drives

    @property
    def initial(self):
        return self.estimator.initial + self.controller.initial

    @property
    def records(self):
        return self.estimator.records + self.controller.records

    @property
    def unchecked(self):
        return self.estimator.unchecked + self.controller.unchecked

    @property
    def switched(self):
        return self.estimator.switched

    @property
    def exact_filters(self):
        return self.estimator.exact_filters or self.controller.exact_filters

    def smooth(self):
        return self.estimator.smooth()

    # The parts' inputs: each sees the sums of its own messages.
    @staticmethod
    def _part(law: Law, inputs: Inputs, upstream: dict | None = None, signs=None) -> Inputs:
        sums = {k: v for k, v in inputs.sums.items() if k in law.messages}
        return dataclasses.replace(inputs, sums=sums, upstream=upstream or {}, signs=signs)

    def split(self, gains: Gains):
        """``(estimator gains, controller gains)``."""
        pick = lambda law: Gains({k: gains[k] for k in law.gain_names})
        return pick(self.estimator), pick(self.controller)

    def message_values(self, model, gains, inputs, state):
        (ge, gc), (se, sc) = self.split(gains), state
        return {**self.estimator.message_values(model, ge, inputs, se),
                **self.controller.message_values(model, gc, inputs, sc)}

    def rates(self, model, gains, inputs, state, shared):
        (ge, gc), (se, sc), est, ctl = self.split(gains), state, self.estimator, self.controller
        oe = est.rates(model, ge, self._part(est, inputs, signs=inputs.signs), se, shared)
        oc = ctl.rates(model, gc, self._part(ctl, inputs, oe.outputs), sc, shared)
        return Out(rates=(oe.rates, oc.rates), tau=oc.tau, outputs={**oe.outputs, **oc.outputs},
                   w=oc.w if oc.w is not None else oe.w)

    def switching_rates(self, gains, state, rates):
        return self.estimator.switching_rates(self.split(gains)[0], state[0], rates[0])

    def sign_coefficient(self, gains):
        return self.estimator.sign_coefficient(self.split(gains)[0])

    def sampled_update(self, gains, state, rates, h, exact=False):
        (ge, gc) = self.split(gains)
        return (self.estimator.sampled_update(ge, state[0], rates[0], h, exact),
                self.controller.sampled_update(gc, state[1], rates[1], h, exact))



def field_dict(state) -> dict:
    """A law state's named fields, ``{name: array}``: a dataclass's fields, a
    dict's items, a composite's ``(estimator state, controller state)`` across
    its parts."""
    if isinstance(state, tuple):
        return {k: v for part in state for k, v in field_dict(part).items()}
    if dataclasses.is_dataclass(state):
        return {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    if isinstance(state, Mapping):
        return dict(state)
    return {}


def with_fields(state, **kw):
    """``state`` with the named fields replaced (:func:`field_dict`'s names);
    an unknown name is a :class:`LawError`."""
    if not kw:
        return state
    unknown = sorted(set(kw) - set(field_dict(state)))
    if unknown:
        raise LawError(f"the law's state has no field {unknown[0]!r}; its fields are {', '.join(field_dict(state))}")
    if isinstance(state, tuple):
        return tuple(with_fields(part, **{k: v for k, v in kw.items() if k in field_dict(part)}) for part in state)
    if dataclasses.is_dataclass(state):
        return dataclasses.replace(state, **kw)
    return {**state, **kw}
