"""Distributed laws (spec section 12): the protocol (:class:`Law`), the
paper's observer (8) and controllers (26)-(30) and (40)-(44) written through
it, the baselines of spec section 12 (``informed29``, ``cheah2006``,
``sign_estimator``), and the names scenarios use for them.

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
from mrmjax.laws.cheah import AdaptiveJacobian
from mrmjax.laws.filtered import FilteredVelocity
from mrmjax.laws.informed import LeaderVelocity, informed29
from mrmjax.laws.measured import MeasuredVelocity
from mrmjax.laws.observer import DistributedObserver
from mrmjax.laws.sign_estimator import SignEstimator

#: The controllers a scenario names: ``None``, the estimator alone (the plant
#: frozen); otherwise a class or factory of the law. A law that ``needs`` an
#: estimator's outputs is fed by the scenario's ``observer``; one that needs
#: none (the informed baselines) runs as it is.
CONTROLLERS = {"observer": None, "c29": MeasuredVelocity, "c43": FilteredVelocity, "informed29": informed29,
               "cheah2006": AdaptiveJacobian}
#: The controller a scenario or sweep file runs when it names none.
DEFAULT_CONTROLLER = "c29"
#: The observer (8)'s gains that Lemma 3's sufficient conditions bound (``mrmjax check``,
#: the tuner's ``objective.lemma3``).
LEMMA3_GAINS = ("k1", "k2", "k3")
#: The estimators a scenario's ``observer`` names (the first the default); each takes ``sign_eps``.
OBSERVERS = {"observer": DistributedObserver, "sign_estimator": SignEstimator}
#: The observer a scenario runs when it names none.
DEFAULT_OBSERVER = "observer"
#: How :class:`~mrmjax.Params` chooses among a law's implementations.
IMPLEMENTATIONS = ("auto", "generic", "jax_vjp")


def resolve(controller: str | Law = DEFAULT_CONTROLLER, *, observer: str | None = None, sign_eps: float = 0.0) -> Law:
    """The law a scenario's ``controller`` and ``observer`` name.

    ``controller``: ``"observer"`` (the estimator alone, the plant frozen),
    ``"c29"`` or ``"c43"`` (each fed by the estimator), ``"informed29"`` or
    ``"cheah2006"`` (informed baselines, no estimator), a composite's name
    ``"ESTIMATOR+CONTROLLER"`` (what :attr:`Law.name` reports for one fed by
    another estimator than the default), or a :class:`Law` itself (returned
    as it is). ``observer``: a name of :data:`OBSERVERS` (default the
    observer (8)), whose ``sgn`` is smoothed with ``sign_eps > 0``; naming one
    for a law that takes no estimator is a :class:`LawError`."""
    if isinstance(controller, Law):
        return controller
    if is_law_file(controller):  # a law from a file (load_law), the path relative to the working directory
        return load_law(controller)
    if isinstance(controller, str) and "+" in controller and controller not in CONTROLLERS:
        est, _, ctl = controller.partition("+")
        if observer not in (None, est):
            raise LawError(f"controller = {controller!r} names the estimator {est!r}, and observer = {observer!r}")
        return resolve(ctl, observer=est, sign_eps=sign_eps)
    if controller in OBSERVERS and controller not in CONTROLLERS:  # an estimator's own name: it alone
        return resolve("observer", observer=controller, sign_eps=sign_eps)
    if controller not in CONTROLLERS:
        raise LawError(f"controller = {controller!r} is unknown; choose one of {', '.join(CONTROLLERS)}")
    name = DEFAULT_OBSERVER if observer is None else observer
    if name not in OBSERVERS:
        raise LawError(f"observer = {name!r} is unknown; choose one of {', '.join(OBSERVERS)}")
    ctl = CONTROLLERS[controller]
    if ctl is None:
        return OBSERVERS[name](sign_eps=float(sign_eps))
    law = ctl()
    if not law.needs:
        if observer is not None and observer != DEFAULT_OBSERVER:
            raise LawError(f"controller = {controller!r} takes no estimator (it is {law.label}); drop observer = "
                           f"{observer!r}")
        return law
    est = OBSERVERS[name](sign_eps=float(sign_eps))
    return Composite(est, law, alias=controller if name == DEFAULT_OBSERVER else f"{name}+{controller}")


def driving_controllers() -> tuple[str, ...]:
    """The registered controller names whose law commands a torque
    (:attr:`Law.drives`): those a closed-loop run (a sweep, the tuner) takes."""
    return tuple(name for name in CONTROLLERS if resolve(name).drives)


__all__ = ["AdaptiveJacobian", "CONTROLLERS", "Composite", "DEFAULT_CONTROLLER", "DEFAULT_OBSERVER",
           "DistributedObserver", "FilteredVelocity", "Gains", "IMPLEMENTATIONS", "Inputs", "LEMMA3_GAINS", "Law",
           "LawError", "LeaderVelocity", "MeasuredVelocity", "OBSERVERS", "Out", "Shared", "SignEstimator",
           "check_gains", "driving_controllers", "field_dict", "informed29", "matvec", "resolve", "sr_solve",
           "tmatvec", "with_fields"]
__all__ += ["is_law_file", "law_file_spec", "load_law"]  # laws from files (mrmjax.laws._from_file)
