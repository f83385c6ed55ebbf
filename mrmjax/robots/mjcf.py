"""MJCF serial chains (stdlib ``xml.etree``): the subset a serial arm needs.

Read: nested ``<body pos quat|euler|axisangle>`` and ``<frame>`` under
``<worldbody>``, one ``hinge`` ``<joint axis>`` (at the body origin) per moving
body, ``<inertial pos quat|euler|axisangle mass diaginertia|fullinertia>``,
``<compiler angle eulerseq>``. Bodies without a joint, and bodies whose
``hinge`` or ``slide`` joint is locked (:mod:`mrmjax.robots._locked`), are
welded to their parent and merged. Not read (each a clear error naming the
file): ``<default>`` classes, ``<include>``, moving joints off the body
origin, moving ``slide`` and ``ball``/``free`` joints, several joints in one
body, inertias left to be inferred from geoms.
"""

from __future__ import annotations

import pathlib

import numpy as np

from mrmjax.robots._locked import branch_error, check_locked
from mrmjax.robots.serial import ModelError, SerialArm, build, check_inertia, inertial_params
from mrmjax.robots.urdf import read_root, transform_inertial


def _vec(el, key, n, where, default=None):
    text = el.get(key)
    if text is None:
        return None if default is None else np.asarray(default, float)
    try:
        v = np.asarray([float(x) for x in text.split()])
    except ValueError:
        raise ModelError(f"{where}: {key}={text!r} is not {n} numbers") from None
    if v.shape != (n,):
        raise ModelError(f"{where}: {key}={text!r} is not {n} numbers")
    return v


def _quat_matrix(w, x, y, z):
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _orientation(el, where, degrees: bool, seq: str) -> np.ndarray:
    given = [k for k in ("quat", "euler", "axisangle", "xyaxes", "zaxis") if el.get(k) is not None]
    if len(given) > 1:
        raise ModelError(f"{where}: give one of quat, euler, axisangle (got {', '.join(given)})")
    scale = np.pi / 180 if degrees else 1.0
    if not given:
        return np.eye(3)
    if given[0] == "quat":
        return _quat_matrix(*_vec(el, "quat", 4, where))
    if given[0] == "axisangle":
        v = _vec(el, "axisangle", 4, where)
        return _axis_angle(v[:3], v[3] * scale)
    if given[0] == "euler":
        ang = _vec(el, "euler", 3, where) * scale
        rot = np.eye(3)
        for ax, a in zip(seq, ang):  # lower case: rotating (intrinsic) axes; upper case: fixed axes
            r = _axis_angle(np.eye(3)["xyz".index(ax.lower())], a)
            rot = rot @ r if ax.islower() else r @ rot
        return rot
    raise ModelError(f"{where}: {given[0]} orientations are not read; give quat, euler or axisangle")


def from_mjcf(path, base_body: str, tip_body: str | None, tool=(0.0, 0.0, 0.0), gravity=None, *,
              locked=None, payload: bool = True, allow_outside_limits: bool = False, parameters: str = "base",
              base_map=None, known_zeros: bool = False) -> SerialArm:
    """A serial arm from the MJCF chain ``base_body`` (``"world"`` for the
    worldbody) → ``tip_body``; ``tool`` in ``tip_body``'s frame; ``gravity``
    defaults to the file's ``<option gravity>`` (MuJoCo's ``0 0 -9.81``).
    ``locked``: ``{joint name: value}``, hinge joints held at an angle (radians,
    as MuJoCo's ``qpos``), slide joints at a position, within their ``range``
    unless ``allow_outside_limits``; their bodies are welded, and those off the
    chain kept as payload unless ``payload=False`` (see
    :func:`mrmjax.robots.from_urdf`). ``parameters``, ``base_map``,
    ``known_zeros``: see :func:`mrmjax.robots.serial.build`."""
    path = pathlib.Path(path)
    root = read_root(path, "MJCF", "mujoco")
    for tag in ("include", "default"):
        if root.find(f".//{tag}") is not None and (tag == "include" or len(root.find(f".//{tag}"))):
            raise ModelError(f"{path}: <{tag}> is not read; write the chain's attributes out in full")
    comp = root.find("compiler")
    degrees = comp is None or comp.get("angle", "degree") == "degree"
    seq = "xyz" if comp is None else comp.get("eulerseq", "xyz")
    if gravity is None:
        opt = root.find("option")
        gravity = _vec(opt, "gravity", 3, f"{path}: <option>", (0, 0, -9.81)) if opt is not None else (0, 0, -9.81)
    world = root.find("worldbody")
    if world is None:
        raise ModelError(f"{path}: no <worldbody>")

    # Every body's parent element chain (frames are fixed transforms).
    parent = {}
    bodies = {"world": world}
    for el in world.iter():
        for child in el:
            parent[child] = el
            if child.tag == "body":
                name = child.get("name")
                if name is None:
                    continue
                bodies[name] = child
    locked = check_locked(locked, _joint_table(world, degrees, str(path)), str(path),
                          allow_outside_limits=allow_outside_limits) if locked else {}
    for name in (base_body, tip_body):
        if name is not None and name not in bodies:
            raise ModelError(f"{path}: body {name!r} is not in the file; its bodies are {', '.join(sorted(bodies))}")

    def pose(el):
        where = f"{path}: <{el.tag} name={el.get('name')!r}>"
        return _orientation(el, where, degrees, seq), _vec(el, "pos", 3, where, (0, 0, 0))

    def joint_of(body):
        where = f"{path}: body {body.get('name')!r}"
        if body.find("freejoint") is not None:
            raise ModelError(f"{where} has a free joint; a serial chain has a fixed base and hinge joints")
        joints = body.findall("joint")
        if len(joints) > 1:
            raise ModelError(f"{where} has {len(joints)} joints; give each joint its own body")
        if not joints:
            return None
        j = joints[0]
        kind = j.get("type", "hinge")
        if j.get("name") in locked:
            return j
        if kind != "hinge":
            lock = f"; lock it with locked={{{j.get('name')!r}: 0.0}}" if kind == "slide" else ""
            raise ModelError(f"{where}: joint {j.get('name')!r} is of type {kind!r}; only hinge joints move in a "
                             f"chain{lock}")
        if np.any(_vec(j, "pos", 3, where, (0, 0, 0))):
            raise ModelError(f"{where}: joint {j.get('name')!r} is off the body origin (pos ≠ 0); move the body "
                             "frame onto the joint")
        return j

    def held_pose(el):
        """``(R, t, joint)``: ``el``'s frame in its parent's (``x_parent = R x + t``),
        with a locked joint at its value, and the element's moving joint (or None)."""
        rot, t = pose(el)
        j = joint_of(el) if el.tag == "body" else None
        if j is None or j.get("name") not in locked:
            return rot, t, j
        where = f"{path}: joint {j.get('name')!r}"
        axis = _vec(j, "axis", 3, where, (0, 0, 1))
        if np.linalg.norm(axis) == 0:
            raise ModelError(f"{where} has a zero axis")
        axis, value = axis / np.linalg.norm(axis), locked[j.get("name")]
        if j.get("type", "hinge") == "slide":
            return rot, t + rot @ axis * value, None
        r_j, at = _axis_angle(axis, value), _vec(j, "pos", 3, where, (0, 0, 0))  # about the joint's position
        return rot @ r_j, t + rot @ (at - r_j @ at), None

    def inertial(body):
        where = f"{path}: body {body.get('name')!r}"
        el = body.find("inertial")
        if el is None:
            return None
        rot, com = pose(el)
        mass = float(el.get("mass", "nan"))
        if el.get("diaginertia") is not None:
            i_c = np.diag(_vec(el, "diaginertia", 3, where))
        elif el.get("fullinertia") is not None:
            xx, yy, zz, xy, xz, yz = _vec(el, "fullinertia", 6, where)
            i_c = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        else:
            raise ModelError(f"{where}: <inertial> needs diaginertia or fullinertia")
        i_c = rot @ i_c @ rot.T
        check_inertia(mass, i_c, where, allow_point_mass=False)
        return inertial_params(mass, com, i_c)

    # The path tip -> base, through bodies and frames.
    if tip_body is None:
        tip = bodies[base_body]
        while True:
            kids = [c for c in bodies.values() if c is not world and c is not tip and _owner(parent, c) is tip]
            if not kids:
                break
            if len(kids) > 1:
                raise ModelError(f"{path}: the tree branches at body {tip.get('name')!r}; name the chain's end")
            tip = kids[0]
    else:
        tip = bodies[tip_body]
    chain_els, el = [], tip
    while el is not bodies[base_body]:
        if el not in parent:
            raise ModelError(f"{path}: body {tip_body!r} is not below body {base_body!r}")
        chain_els.append(el)
        el = parent[el]
    chain_els.reverse()
    on_chain = set(map(id, chain_els))

    def welded(el, rot, t):
        """π of the bodies welded (or held by locked joints) to ``el`` off the chain,
        in the frame x = rot x_el + t."""
        pi = np.zeros(10)
        for c in el:
            if c.tag not in ("body", "frame") or id(c) in on_chain:
                continue
            r_c, t_c, moving = held_pose(c)
            if moving is not None and moving.get("name") is None:
                raise ModelError(f"{path}: body {c.get('name')!r} moves and branches off the chain; a serial arm "
                                 "has no moving side branches: name its joint and lock it with locked={name: 0.0}, "
                                 "or cut it from the file")
            if moving is not None:
                raise branch_error(str(path), moving.get("name"), moving.get("type", "hinge"),
                                   f"{base_body!r} → {tip_body!r}")
            if not payload and c.tag == "body" and c.find("joint") is not None:
                continue  # held by a locked joint: left out
            r2, t2 = rot @ r_c, rot @ t_c + t
            own = inertial(c) if c.tag == "body" else None
            if own is not None:
                pi = pi + transform_inertial(own, r2, t2)
            pi = pi + welded(c, r2, t2)
        return pi

    chain, links, rot_acc, t_acc = [], [], None, None
    for el in chain_els:
        r_e, t_e, j = held_pose(el)
        label = el.get("name") or el.tag
        chain.append(("fixed", r_e, t_e, label))
        if j is not None:
            chain += [("joint", _vec(j, "axis", 3, f"{path}: joint {j.get('name')!r}", (0, 0, 1)), 0.0, label),
                      ("body",)]
            own = inertial(el)
            if own is None:
                raise ModelError(f"{path}: body {label!r} has no <inertial>; give it one (inertias are not "
                                 "inferred from geoms here)")
            rot_acc, t_acc = np.eye(3), np.zeros(3)
            links.append(own + welded(el, rot_acc, t_acc))
        elif links:
            t_acc, rot_acc = rot_acc @ t_e + t_acc, rot_acc @ r_e
            own = inertial(el) if el.tag == "body" else None
            links[-1] = links[-1] + (transform_inertial(own, rot_acc, t_acc) if own is not None else 0.0) \
                + welded(el, rot_acc, t_acc)
    if not links:
        raise ModelError(f"{path}: no moving hinge joint between {base_body!r} and {tip_body!r}")
    return build(path.name, chain, links, tool, gravity, parameters=parameters, base_map=base_map,
                 known_zeros=known_zeros, where=str(path))


def _joint_table(world, degrees: bool, where: str) -> dict:
    """Every named joint under ``world`` as ``{name: (kind, lower, upper)}`` in
    :func:`mrmjax.robots._locked.check_locked`'s terms (hinge: revolute,
    slide: prismatic; the limits from ``range`` unless ``limited="false"``)."""
    kinds = {"hinge": "revolute", "slide": "prismatic"}
    table = {}
    for j in world.iter("joint"):
        if j.get("name") is None:
            continue
        kind = kinds.get(j.get("type", "hinge"), j.get("type"))
        lower = upper = None
        if j.get("range") is not None and j.get("limited", "auto") != "false" and kind in kinds.values():
            lower, upper = _vec(j, "range", 2, f"{where}: joint {j.get('name')!r}")
            if kind == "revolute" and degrees:
                lower, upper = np.deg2rad(lower), np.deg2rad(upper)
            lower, upper = float(lower), float(upper)
        table[j.get("name")] = (kind, lower, upper)
    for j in world.iter("freejoint"):
        if j.get("name") is not None:
            table[j.get("name")] = ("free", None, None)
    return table


def _owner(parent, el):
    """The body an element hangs from through frames."""
    p = parent[el]
    while p.tag == "frame":
        p = parent[p]
    return p
