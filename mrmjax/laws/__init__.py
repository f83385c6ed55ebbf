"""Distributed laws (spec section 12): the protocol (:class:`Law`), the
paper's observer (8) and controllers (26)-(30) and (40)-(44) written through
it, and the names scenarios use for them.

A law of your own is a subclass of :class:`Law` in any file
(docs/laws.md); :func:`resolve` turns a scenario's ``controller`` (and
``observer``) into the law the network runs. A registered fast implementation
of a law on a robot (the closed form of (8)+(29) on the planar arm,
:mod:`mrmjax.laws._c29_planar`) says where it applies; :func:`mrmjax.implementation`
chooses among them.
"""

from __future__ import annotations

from mrmjax._linalg import matvec, sr_solve, tmatvec
from mrmjax.laws._base import Composite, Gains, Inputs, Law, LawError, Out, Shared, check_gains, field_dict, with_fields
from mrmjax.laws._from_file import absolute as law_file_spec, is_law_file, load_law
from mrmjax.laws.filtered import FilteredVelocity
from mrmjax.laws.measured import MeasuredVelocity
from mrmjax.laws.observer import DistributedObserver

#: The controllers a scenario names, each fed by the observer unless it is one.
CONTROLLERS = {"observer": None, "c29": MeasuredVelocity, "c43": FilteredVelocity}
#: The controller a scenario or sweep file runs when it names none.
DEFAULT_CONTROLLER = "c29"
#: The observer (8)'s gains that Lemma 3's sufficient conditions bound (``mrmjax check``,
#: the tuner's ``objective.lemma3``).
LEMMA3_GAINS = ("k1", "k2", "k3")
#: The estimators a scenario's ``observer`` names.
OBSERVERS = {"observer": DistributedObserver}
#: How :class:`~mrmjax.Params` chooses among a law's implementations.
IMPLEMENTATIONS = ("auto", "generic", "jax_vjp")


def resolve(controller: str | Law = DEFAULT_CONTROLLER, *, sign_eps: float = 0.0) -> Law:
    """The law a scenario's ``controller`` names: ``"observer"`` (the observer
    (8) alone, the plant frozen), ``"c29"`` or ``"c43"`` (each fed by the
    observer (8), whose ``sgn`` is smoothed with ``sign_eps > 0``), or a
    :class:`Law` itself (returned as it is), or ``"path.py:Class"``, a law
    from a file (:func:`load_law`, the path relative to the working directory)."""
    if isinstance(controller, Law):
        return controller
    if is_law_file(controller):
        return load_law(controller)
    if controller not in CONTROLLERS:
        raise LawError(f"controller = {controller!r} is unknown; choose one of {', '.join(CONTROLLERS)}")
    observer = DistributedObserver(sign_eps=float(sign_eps))
    ctl = CONTROLLERS[controller]
    return observer if ctl is None else Composite(observer, ctl(), alias=controller)


def driving_controllers() -> tuple[str, ...]:
    """The registered controller names whose law commands a torque
    (:attr:`Law.drives`): those a closed-loop run (a sweep, the tuner) takes."""
    return tuple(name for name in CONTROLLERS if resolve(name).drives)


__all__ = ["CONTROLLERS", "Composite", "DEFAULT_CONTROLLER", "DistributedObserver", "FilteredVelocity", "Gains",
           "IMPLEMENTATIONS", "Inputs", "LEMMA3_GAINS", "Law", "LawError", "MeasuredVelocity", "OBSERVERS", "Out",
           "Shared", "check_gains", "driving_controllers", "field_dict", "matvec", "resolve",
           "sr_solve", "tmatvec", "with_fields"]
__all__ += ["is_law_file", "law_file_spec", "load_law"]  # laws from files (mrmjax.laws._from_file)
