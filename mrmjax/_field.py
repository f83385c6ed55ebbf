"""Which field a network gets: :func:`system_for`, the one place that looks
at the robot and the controller to choose a :class:`~mrmjax._system.System`
(:mod:`mrmjax._system` says what that is). A new robot, controller or
execution model that needs its own field is a new branch here, not a change
to ``mrmjax._rollout`` or ``mrmjax._integrate``.
"""

from __future__ import annotations

import jax

from mrmjax import _closed_form as closed_form
from mrmjax._system import Aux, MinorField, Params, State, StateField, System


def system_for(params: Params) -> System:
    """The :class:`System` of ``params``: the one place that chooses a field by
    robot and controller. Controller (29) on planar two-link arms takes the
    closed form (:mod:`mrmjax._closed_form`, the same field to round-off);
    everything else the generic pipeline, on the State for adaptive steps and
    component-major (:mod:`mrmjax._minor`) for fixed steps and batches."""
    if closed_form.applies(params):
        return closed_form.c29_system(params)
    # The generic field is large, so an adaptive step holds it once, its stages
    # in a loop (for the paper's arm under (43), sim3's 20 s, measured: compile
    # 31 -> 19 s of CPU and the run 6.9 -> 4.3 s; the closed form loops too).
    generic = StateField(params, unroll=False)
    return System(state=generic, fixed=MinorField(params),
                  batched=lambda batch_params: MinorField(params, True, batch_params))


def evaluate(params: Params, state: State, t: jax.Array, signs=None) -> tuple[State, Aux]:
    """The vector field and what it computes on the way: ``(dstate/dt, aux)``
    (:func:`system_for`'s choice). ``signs`` (N, n_x), if given, holds the
    observer's ``sgn`` at its values that are not NaN. A
    :class:`~mrmjax.SwitchingGraph` is taken at its graph in force at ``t``."""
    params = params.replace(graph=params.graph.active(t))
    return system_for(params).state.rates(state, t, signs)


def vector_field(params: Params, state: State, t: jax.Array) -> State:
    """``dstate/dt = f(params, state, t)`` for the whole network."""
    return evaluate(params, state, t)[0]
