"""URDF serial chains (stdlib ``xml.etree``), checked at load time.

The chain runs from ``base_link`` down to ``tip_link``. Fixed and locked
joints (:mod:`mrmjax.robots._locked`) are merged: on the chain they become
known rotations with translation parameters, and the inertias of the links
they hold (on the chain or hanging off it) are added to the moving link they
hang from. Only ``<link>``/``<joint>`` kinematics and ``<inertial>`` are read
(meshes, ``package://`` references and the rest are ignored). Every error
names the file.
"""

from __future__ import annotations

import pathlib
import xml.etree.ElementTree as ET

import numpy as np

from mrmjax.robots._locked import branch_error, check_locked
from mrmjax.robots.serial import ModelError, SerialArm, build, check_inertia, inertial_params

_MOVING = ("revolute", "continuous")


def _floats(text, n, where, default=None):
    if text is None:
        if default is None:
            raise ModelError(f"{where}: missing")
        return np.asarray(default, float)
    try:
        v = np.asarray([float(x) for x in text.split()])
    except ValueError:
        raise ModelError(f"{where}: {text!r} is not {n} numbers") from None
    if v.shape != (n,):
        raise ModelError(f"{where}: {text!r} is not {n} numbers")
    return v


def rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _origin(el, where):
    o = el.find("origin")
    if o is None:
        return np.eye(3), np.zeros(3)
    return rpy_matrix(_floats(o.get("rpy"), 3, f"{where} origin rpy", (0, 0, 0))), _floats(
        o.get("xyz"), 3, f"{where} origin xyz", (0, 0, 0))


def _link_inertia(link, where) -> np.ndarray:
    """``π`` of a link about its own frame (zeros if it has no ``<inertial>``)."""
    el = link.find("inertial")
    if el is None:
        return np.zeros(10)
    rot, com = _origin(el, f"{where} <inertial>")
    m_el, i_el = el.find("mass"), el.find("inertia")
    if m_el is None or i_el is None:
        raise ModelError(f"{where}: <inertial> needs <mass value=.../> and <inertia ixx=... izz=.../>")
    try:
        mass = float(m_el.get("value"))
        xx, xy, xz, yy, yz, zz = (float(i_el.get(k, 0.0)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
    except (TypeError, ValueError):
        raise ModelError(f"{where}: <mass> and <inertia> attributes must be numbers") from None
    if mass == 0.0 and not any((xx, xy, xz, yy, yz, zz)):
        return np.zeros(10)  # a massless frame (a tool or flange link); a moving link without mass is refused later
    i_c = rot @ np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) @ rot.T
    check_inertia(mass, i_c, where, allow_point_mass=False)
    return inertial_params(mass, com, i_c)


def transform_inertial(pi, rot, t) -> np.ndarray:
    """``π`` of a body given in frame B, expressed in frame A where ``x_A = R x_B + t``."""
    m, h, i_o = pi[0], pi[1:4], np.array([[pi[4], pi[5], pi[6]], [pi[5], pi[7], pi[8]], [pi[6], pi[8], pi[9]]])
    if m == 0.0:
        return np.zeros(10)
    c = h / m
    s = lambda v: np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    i_c = i_o - m * s(c).T @ s(c)
    return inertial_params(m, rot @ c + t, rot @ i_c @ rot.T)


def read_root(path: pathlib.Path, kind: str, tag: str) -> ET.Element:
    """The root element of the XML robot description ``path`` (``kind``: URDF,
    MJCF), which must be ``<tag>``; a :class:`ModelError` naming the file otherwise."""
    if not path.is_file():
        raise ModelError(f"{path}: no such {kind} file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ModelError(f"{path}: not valid XML: {err}") from None
    if root.tag != tag:
        raise ModelError(f"{path}: the root element is <{root.tag}>, not <{tag}>")
    return root


def _axis(el, where) -> np.ndarray:
    """A joint's unit axis (URDF's default ``1 0 0``)."""
    a = el.find("axis")
    axis = _floats(a.get("xyz") if a is not None else None, 3, f"{where} axis", (1, 0, 0))
    if np.linalg.norm(axis) == 0:
        raise ModelError(f"{where} has a zero axis")
    return axis / np.linalg.norm(axis)


def axis_rotation(axis, angle) -> np.ndarray:
    """The rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _limits(el, kind, where):
    """``(lower, upper)`` of a revolute or prismatic joint's ``<limit>``; ``None`` where absent."""
    lim = el.find("limit")
    if kind not in ("revolute", "prismatic") or lim is None:
        return None, None
    try:
        return tuple(float(lim.get(k)) if lim.get(k) is not None else None for k in ("lower", "upper"))
    except ValueError:
        raise ModelError(f"{where}: <limit lower=... upper=...> must be numbers") from None


def from_urdf(path, base_link: str, tip_link: str | None, tool=(0.0, 0.0, 0.0), gravity=(0.0, 0.0, -9.81), *,
              locked=None, payload: bool = True, allow_outside_limits: bool = False, armature: bool = False,
              friction: bool = False, parameters: str = "base", base_map=None, known_zeros: bool = False) -> SerialArm:
    """A serial arm from the URDF chain ``base_link`` → ``tip_link``.

    ``tool`` is the task point in ``tip_link``'s frame; ``gravity`` the vector in
    ``base_link``'s frame. ``tip_link = None`` takes the only leaf below
    ``base_link`` (an error where the tree branches). Joints on the chain must be
    ``revolute``/``continuous`` (moving), ``fixed``, or locked.

    ``locked``: ``{joint name: value}``, joints held at an angle (revolute,
    continuous) or a position (prismatic), in the chain or beyond it; within
    the joint's ``<limit>`` unless ``allow_outside_limits``. A locked joint in
    the chain is a known fixed transform; the links hanging from the chain by
    fixed or locked joints are payload, their inertia lumped into the moving
    link that carries them (Pinocchio's ``buildReducedModel``); ``payload =
    False`` leaves out those held by locked joints. ``friction``: viscous
    friction from ``<dynamics damping=...>``; ``armature``: rotor inertias (0:
    URDF has no tag for them). ``parameters``, ``base_map``, ``known_zeros``:
    what ``a_d`` is (:func:`mrmjax.robots.serial.build`).
    """
    path = pathlib.Path(path)
    root = read_root(path, "URDF", "robot")
    links = {el.get("name"): el for el in root.findall("link")}
    joints, parent_of, children = {}, {}, {}
    for el in root.findall("joint"):
        name = el.get("name")
        p, c = el.find("parent"), el.find("child")
        if p is None or c is None:
            raise ModelError(f"{path}: joint {name!r} needs <parent link=.../> and <child link=.../>")
        p, c = p.get("link"), c.get("link")
        for ln in (p, c):
            if ln not in links:
                raise ModelError(f"{path}: joint {name!r} names link {ln!r}, which the file does not define")
        if c in parent_of:
            raise ModelError(f"{path}: link {c!r} has two parent joints ({joints[parent_of[c]].get('name')!r} and "
                             f"{name!r}): a closed loop, which a serial chain cannot have")
        joints[name] = el
        parent_of[c] = name
        children.setdefault(p, []).append(name)
    if locked:
        table = {n: (el.get("type"), *_limits(el, el.get("type"), f"{path}: joint {n!r}")) for n, el in joints.items()}
        locked = check_locked(locked, table, str(path), allow_outside_limits=allow_outside_limits)
    locked = locked or {}
    for ln in (base_link, tip_link):
        if ln is not None and ln not in links:
            raise ModelError(f"{path}: link {ln!r} is not in the file; its links are {', '.join(sorted(links))}")
    if tip_link is None:
        tip_link = base_link
        while children.get(tip_link):
            if len(children[tip_link]) > 1:
                raise ModelError(f"{path}: the tree branches at link {tip_link!r}; name the chain's end with tip_link")
            tip_link = joints[children[tip_link][0]].find("child").get("link")
    # The path tip -> base.
    path_joints, ln, seen = [], tip_link, set()
    while ln != base_link:
        if ln not in parent_of or ln in seen:
            raise ModelError(f"{path}: link {tip_link!r} is not below link {base_link!r}")
        seen.add(ln)
        path_joints.append(parent_of[ln])
        ln = joints[parent_of[ln]].find("parent").get("link")
    path_joints.reverse()

    def kind(jn):
        t = joints[jn].get("type")
        if jn in locked:
            return "locked"
        if t in _MOVING or t == "fixed":
            return t
        if t == "prismatic":
            raise ModelError(f"{path}: joint {jn!r} is prismatic; only revolute/continuous joints move in a chain "
                             f"(the kinematic parameterisation assumes rotations): lock it with "
                             f"locked={{{jn!r}: 0.0}}")
        raise ModelError(f"{path}: joint {jn!r} is of type {t!r}; a serial chain needs revolute, continuous or "
                         "fixed joints (floating and planar joints are not actuated chains)")

    def held(jn):
        """``(R, t)`` of a fixed or locked joint: ``x_parent = R x_child + t``."""
        rot, t = _origin(joints[jn], f"{path}: joint {jn!r}")
        if jn not in locked:
            return rot, t
        axis = _axis(joints[jn], f"{path}: joint {jn!r}")
        if joints[jn].get("type") == "prismatic":
            return rot, t + rot @ axis * locked[jn]
        return rot @ axis_rotation(axis, locked[jn]), t

    def fixed_subtree(link, rot, t, skip):
        """``π`` of ``link`` and every link hanging from it by fixed or locked
        joints (except along ``skip``), in the frame where ``x = rot x_link + t``."""
        pi = transform_inertial(_link_inertia(links[link], f"{path}: link {link!r}"), rot, t)
        for jn in children.get(link, []):
            if jn == skip:
                continue
            if joints[jn].get("type") != "fixed" and jn not in locked:
                raise branch_error(str(path), jn, joints[jn].get("type"), f"{base_link!r} → {tip_link!r}")
            if jn in locked and not payload:
                continue
            r_j, t_j = held(jn)
            pi = pi + fixed_subtree(joints[jn].find("child").get("link"), rot @ r_j, rot @ t_j + t, None)
        return pi

    kinds = [kind(jn) for jn in path_joints]  # the chain's own errors first
    chain, bodies, damping, movers = [], [], [], []
    rot_acc, t_acc = None, None  # current link's frame in its body's frame
    for i, (jn, k) in enumerate(zip(path_joints, kinds)):
        el = joints[jn]
        r_j, t_j = held(jn)
        chain.append(("fixed", r_j, t_j, jn))
        child = el.find("child").get("link")
        nxt = path_joints[i + 1] if i + 1 < len(path_joints) else None
        if k in _MOVING:
            chain += [("joint", _axis(el, f"{path}: joint {jn!r}"), 0.0, jn), ("body",)]
            dyn = el.find("dynamics")
            damping.append(float(dyn.get("damping", 0.0)) if dyn is not None else 0.0)
            rot_acc, t_acc = np.eye(3), np.zeros(3)
            movers.append(jn)
            bodies.append(fixed_subtree(child, rot_acc, t_acc, nxt))
        elif bodies:  # a fixed or locked link after a moving one: merged into that body
            t_acc, rot_acc = rot_acc @ t_j + t_acc, rot_acc @ r_j
            bodies[-1] = bodies[-1] + fixed_subtree(child, rot_acc, t_acc, nxt)
    if not bodies:
        raise ModelError(f"{path}: no moving revolute joint between {base_link!r} and {tip_link!r}")
    for jn, pi in zip(movers, bodies):
        if pi[0] <= 0:
            raise ModelError(f"{path}: the links moved by joint {jn!r} have no mass; give them an <inertial>")
    n = len(bodies)
    return build(path.name, chain, bodies, tool, gravity, armature=[0.0] * n if armature else None,
                 friction=damping if friction else None, parameters=parameters, base_map=base_map,
                 known_zeros=known_zeros, where=str(path))
