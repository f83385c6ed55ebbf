"""Locked joints: joints of a description held at a given value.

A 6- or 7-DOF arm drives a 3-D task with three of its joints (``n_q = n_x``,
spec section 9); the others are locked: a revolute joint at its angle, a
prismatic one at its position. A locked joint is then a known fixed transform,
in the chain (its translations combine with the fixed ones around it, as for a
fixed joint) or beyond it, where the links it holds are payload of the moving
link that carries them, lumped into that link's inertia as Pinocchio's
``buildReducedModel`` does. The parsers (:mod:`mrmjax.robots.urdf`,
:mod:`mrmjax.robots.mjcf`) check the values here, at load time.
"""

from __future__ import annotations

import math
from typing import Mapping

from mrmjax.robots.serial import ModelError

#: Joint kinds that hold one value (URDF names; MJCF's ``hinge``/``slide`` map onto them).
LOCKABLE = ("revolute", "continuous", "prismatic")


def check_locked(locked: Mapping[str, float] | None, joints: Mapping[str, tuple[str, float | None, float | None]],
                 where: str, *, allow_outside_limits: bool) -> dict[str, float]:
    """The locked values as ``{joint name: float}``, checked against the
    description's ``joints`` (name → ``(kind, lower, upper)``, limits ``None``
    where the file gives none); a :class:`ModelError` for a name the file does
    not have, a joint that cannot be locked, a value that is not a finite
    number, or, unless ``allow_outside_limits``, one outside the joint's limits."""
    if locked is None:
        return {}
    if not isinstance(locked, Mapping):
        raise ModelError(f"{where}: locked must map joint names to values, e.g. {{'wrist_1_joint': 0.3}}; "
                         f"got {locked!r}")
    movable = sorted(n for n, (kind, _, _) in joints.items() if kind in LOCKABLE)
    out = {}
    for name, value in locked.items():
        if name not in joints:
            raise ModelError(f"{where}: locked joint {name!r} is not in the file; its joints that can be locked are "
                             f"{', '.join(movable) or '(none)'}")
        kind, lower, upper = joints[name]
        if kind not in LOCKABLE:
            raise ModelError(f"{where}: joint {name!r} is {kind}; only revolute, continuous and prismatic joints "
                             "take a locked value" + ("; drop it from locked" if kind == "fixed" else ""))
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ModelError(f"{where}: locked value of joint {name!r} is {value!r}; give a finite number "
                             f"({'metres' if kind == 'prismatic' else 'radians'})")
        value = float(value)
        outside = (lower is not None and value < lower) or (upper is not None and value > upper)
        if outside and not allow_outside_limits:
            raise ModelError(f"{where}: locked value {value} of joint {name!r} is outside its limits "
                             f"[{lower}, {upper}]; give a value within them, or pass allow_outside_limits=True "
                             "to hold it there anyway")
        out[name] = value
    return out


def branch_error(where: str, joint: str, kind: str, chain: str) -> ModelError:
    """The error for a moving joint that is neither on the chain nor locked,
    naming ``locked`` as the way out."""
    return ModelError(f"{where}: joint {joint!r} ({kind}) branches off the chain {chain}; a serial arm has no "
                      f"moving side branches: lock it with locked={{{joint!r}: 0.0}} (its links are then kept as "
                      "payload), or cut it from the file")
