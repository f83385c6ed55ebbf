"""Scenarios as TOML files (stdlib ``tomllib``), validated eagerly.

Every key is checked against :data:`SCHEMA` before anything is traced: an
unknown key, a wrong type, a wrong shape, a NaN or a negative gain raises
:class:`ScenarioError` naming the key and saying how to mend it. A file may
``extends = "sim2"`` (an embedded name or a path) and override only what differs.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import math
import pathlib
import tomllib
from typing import Any

import jax.numpy as jnp
import numpy as np

from mrmjax import robots
from mrmjax.network._graph import Graph, GraphError, SwitchingGraph, from_edges, validate
from mrmjax.solvers._integrate import RK4, Adaptive
from mrmjax.network._leader import LeaderError, leader_from_config
from mrmjax.solvers._sampled import SamplingError, grid as _sample_grid, sampling as _sampling
from mrmjax.network._system import Params, State, initial_state
from mrmjax.laws import (CONTROLLERS, DEFAULT_CONTROLLER, OBSERVERS, LawError, check_gains, is_law_file, law_file_spec,
                         resolve)
from mrmjax.robots import _robot_data

BUILTIN = ("sim1a", "sim1b", "sim2", "sim3")  # the paper's (what `mrmjax reproduce` runs)
#: Every embedded scenario name; planar2_generic is sim2 through the general serial-arm model, spatial3 a
#: PUMA 560 team, mixed3 a mixed team of two 3-DOF models, ur5_team and panda_team real arms (example-robot-data) at
#: the corners of a square.
EMBEDDED = BUILTIN + ("planar2_generic", "spatial3", "mixed3", "ur5_team", "panda_team")

#: Defaults for what a file may omit: the paper's gains and arm, spec section 8.
DEFAULTS: dict[str, Any] = {
    "controller": DEFAULT_CONTROLLER,
    "horizon": 20.0,
    "save_every": 0.01,
    "leader": {"kind": "circle", "center": [1.0, 1.0], "radius": 0.5, "omega": 1.0, "phase": 0.0},
    "robot": {"model": "planar2", "gravity": False, "g": 9.81, "l1": 1.0, "l2": 1.2, "m1": 1.0, "m2": 1.0,
              "lg1": 0.5, "lg2": 0.6, "base": [0.0, 0.0]},
    "singularity": {"w0": 0.5, "mu0": 0.3},
    "observer": {"sign_eps": 0.0},
    "integrator": {"method": "adaptive"},
}

from mrmjax._config import ANY, BOOL as _BOOL, INT as _INT, LIST as _LIST, NUM as _NUM, NUMBERS as _NUMBERS, STR as _STR
from mrmjax._config import ScenarioError, check_keys, merge as _merge, require_x64  # noqa: F401 (ScenarioError: re-exported)

SCHEMA: dict[str, Any] = {
    "extends": _STR, "name": _STR, "description": _STR, "controller": _STR, "horizon": _NUM, "save_every": _NUM,
    "graph": {"n_agents": _INT, "edges": _LIST, "adjacency": _LIST, "leader_access": _LIST,
              "leader_weight": _NUM, "allow_indefinite_h": _BOOL, "directed": _BOOL, "note": _STR,
              "schedule": _LIST, "switching": {"set": _LIST, "dwell": _NUM, "seed": _INT}},
    # kinds and their keys: mrmjax.network._leader.LEADER_KEYS
    "leader": {"kind": _STR, "center": _LIST, "radius": _NUM, "omega": ANY, "phase": ANY, "normal": _LIST, "axes": _LIST,
               "rise": _NUM, "amplitude": _LIST, "offset": _LIST, "points": _LIST, "times": _LIST, "period": _NUM,
               "closed": _BOOL},
    "robot": {"model": _STR, "gravity": ANY, "g": _NUM, "l1": ANY, "l2": ANY, "m1": ANY, "m2": ANY,
              "lg1": ANY, "lg2": ANY, "base": _LIST,
              # base orientation: rpy [r, p, y] (3-D task) or a yaw (radians), for the team or one per agent
              "base_rpy": _LIST, "base_yaw": ANY,
              # serial arms (model = "dh", "urdf" or "mjcf"), spec section 9; locked: {joint name = value}
              "convention": _STR, "table": _LIST, "file": _STR, "base_link": _STR, "tip_link": _STR, "tool": _LIST,
              "parameters": _STR, "base_map": _LIST, "known_zeros": _BOOL, "armature": _BOOL, "friction": _BOOL,
              "locked": ANY, "payload": _BOOL, "allow_outside_limits": _BOOL,
              # a mixed team: [[robot.group]] tables, each a robot table with agents, ahat_k, ahat_d
              "group": _LIST},
    "gains": _NUMBERS,  # the law's own gain names (mrmjax.laws.Law.gain_names), checked against the law
    "singularity": {"w0": _NUM, "mu0": _NUM},
    # observer = "NAME" (an estimator of mrmjax.laws.OBSERVERS, for a controller fed by one) is read as
    # [observer] name = "NAME"; sign_eps smooths its sgn (for gradients)
    "observer": {"name": _STR, "sign_eps": _NUM},
    "implementation": {"tau_max": ANY, "control_period": _NUM, "substeps": _INT, "filter_update": _STR,
                       "noise_q": _NUM, "noise_dq": _NUM, "noise_X": _NUM, "noise_dX": _NUM, "quantization_q": _NUM,
                       "seed": _INT, "delay": ANY, "loss": ANY, "leader_delay": ANY},
    "initial": {"q": _LIST, "qd": _LIST, "vhat": _LIST, "ahat_k": _LIST, "ahat_d": _LIST, "ahat_k_error": ANY,
                "ahat_d_error": ANY},
    "integrator": {"method": _STR, "rtol": _NUM, "atol": _NUM, "safety": _NUM, "h_max": _NUM, "h_min": _NUM, "n_power": _INT,
                   "n_power_init": _INT, "max_steps": _INT, "dt": _NUM, "schedule": _LIST, "checkpoint": _BOOL,
                   "locate_switches": _BOOL, "h_switch_min": _NUM},
}


#: The initial values of a law's state that ``[initial]`` gives (a law's ``initial`` names some of them).
INITIAL_VALUES = ("vhat", "ahat_k", "ahat_d")

#: A ``[[robot.group]]`` table: a ``[robot]`` table of one model, its agents
#: (1-based) and their initial estimates (the models' parameter vectors differ).
GROUP_SCHEMA: dict[str, Any] = {**{k: v for k, v in SCHEMA["robot"].items() if k != "group"},
                                "agents": _LIST, "ahat_k": _LIST, "ahat_d": _LIST}


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario: what :func:`mrmjax.simulate` needs, plus its name.

    ``config`` is the merged, checked dictionary it was built from.
    """

    name: str
    description: str
    horizon: float
    save_every: float
    integrator: RK4 | Adaptive
    params: Params
    state0: State
    config: dict


# -- reading -----------------------------------------------------------------------
def _builtin_text(name: str) -> str:
    return importlib.resources.files("mrmjax.scenarios").joinpath(f"{name}.toml").read_text()


def read_config(source: str | pathlib.Path | dict, _depth: int = 0) -> dict:
    """The merged dict of a scenario: an embedded name, a TOML path or a dict,
    with ``extends`` resolved. Raises :class:`ScenarioError`."""
    if _depth > 8:
        raise ScenarioError("extends: chain longer than 8 (is there a cycle?)")
    if isinstance(source, dict):
        cfg, where = copy.deepcopy(source), "<dict>"
    else:
        where = str(source)
        if where in EMBEDDED:
            text = _builtin_text(where)
        else:
            p = pathlib.Path(where)
            if not p.is_file():
                raise ScenarioError(f"scenario {where!r} is neither an embedded name ({', '.join(EMBEDDED)}) nor a file")
            text = p.read_text()
        try:
            cfg = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ScenarioError(f"{where}: not valid TOML: {err}") from None
    _observer_table(cfg)
    _check_keys(cfg, SCHEMA, "")
    rob = cfg.get("robot", {})
    tables = [rob]
    for i, grp in enumerate(rob.get("group", [])):
        if not isinstance(grp, dict):
            raise ScenarioError(f"{where}: robot.group[{i + 1}] must be a table ([[robot.group]]), got {grp!r}")
        _check_keys(grp, GROUP_SCHEMA, f"robot.group[{i + 1}].")
        tables.append(grp)
    for tab in tables:
        # a robot file is relative to the scenario file; robot-data:... names a file of example-robot-data
        if "file" in tab and not isinstance(source, dict) and not tab["file"].startswith(_robot_data.PREFIX):
            tab["file"] = str(pathlib.Path(where).parent / tab["file"]) if where not in EMBEDDED else str(
                importlib.resources.files("mrmjax.scenarios").joinpath(tab["file"]))
    if is_law_file(cfg.get("controller")):  # a law's file is relative to the scenario file, as a robot's
        folder = (pathlib.Path.cwd() if isinstance(source, dict) else importlib.resources.files("mrmjax.scenarios")
                  if where in EMBEDDED else pathlib.Path(where).parent)
        cfg["controller"] = law_file_spec(cfg["controller"], folder)
    parent = cfg.pop("extends", None)
    if parent is not None and parent not in EMBEDDED and not isinstance(source, dict):
        sibling = pathlib.Path(where).parent / parent  # a relative path is relative to the extending file
        parent = str(sibling) if sibling.is_file() else parent
    if parent is not None:
        base = read_config(parent, _depth + 1)
        base.pop("name", None)
        cfg = _overlay(base, cfg)
    return cfg


def _model(cfg: dict) -> str | None:
    rob = cfg.get("robot", {})
    return "group" if "group" in rob else rob.get("model")


def _kind(cfg: dict) -> str | None:
    return cfg.get("leader", {}).get("kind")


def _observer_table(cfg: dict) -> None:
    """``observer = "NAME"`` as the table ``[observer] name = "NAME"`` (in place),
    so that a file extending it, or an override of ``observer.sign_eps``, merges
    key by key."""
    obs = cfg.get("observer")
    if isinstance(obs, str):
        cfg["observer"] = {"name": obs}
    elif obs is not None and not isinstance(obs, dict):
        raise ScenarioError(f"'observer' must be an estimator's name ({', '.join(OBSERVERS)}) or a table "
                            f"([observer] sign_eps = ...), got {obs!r}")


def _law_names(cfg: dict) -> tuple:
    """``(controller, observer name)`` that a (merged or partial) config names."""
    obs = cfg.get("observer")
    return cfg.get("controller", DEFAULTS["controller"]), obs.get("name") if isinstance(obs, dict) else None


def _overlay(base: dict, over: dict) -> dict:
    """``over`` merged over ``base``; another robot model or another kind of
    leader in ``over`` replaces ``base``'s whole ``[robot]`` / ``[leader]`` table,
    an estimate given one way (values or relative errors) the other, and
    another law (``controller`` or ``observer``) keeps only its own of the
    gains inherited."""
    base = dict(base)
    if _model(over) is not None and _model(over) != (_model(base) or "planar2"):
        base.pop("robot", None)
    if _kind(over) is not None and _kind(over) != (_kind(base) or "circle"):
        base.pop("leader", None)
    old_ctl, old_obs = _law_names(base)
    new_ctl = over.get("controller", old_ctl)
    new_obs = _law_names(over)[1] or old_obs
    if (new_ctl, new_obs) != (old_ctl, old_obs) and "gains" in base:
        # Another law: the gains inherited are those of the law extended; keep only the new law's.
        try:
            names = resolve(new_ctl, observer=new_obs).gain_names
        except LawError:
            names = ()
        base["gains"] = {k: v for k, v in base["gains"].items() if k in names}
    if "initial" in base and "initial" in over:
        base["initial"] = {k: v for k, v in base["initial"].items()
                           if not {k + "_error", k.removesuffix("_error")} & set(over["initial"]) - {k}}
    return _merge(base, over)


def _check_keys(cfg: dict, schema: dict, prefix: str) -> None:
    check_keys(cfg, schema, ScenarioError, prefix)


def _numbers_only(value) -> bool:
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _array(value, shape: tuple, path: str, *, broadcast_from: tuple | None = None) -> np.ndarray:
    if not isinstance(value, np.ndarray) and not _numbers_only(value):
        raise ScenarioError(f"{path!r} must be numbers of shape {shape}, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ScenarioError(f"{path!r} must be numbers of shape {shape}, got {value!r}") from None
    if broadcast_from is not None and arr.shape == broadcast_from:
        arr = np.broadcast_to(arr, shape).copy()
    if arr.shape != shape:
        hint = f" (or {broadcast_from}, shared by every agent)" if broadcast_from is not None else ""
        raise ScenarioError(f"{path!r} must have shape {shape}{hint}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{path!r} contains NaN or inf; every entry must be finite")
    return arr


def _positive(value: float, path: str, *, strict: bool) -> float:
    if (value <= 0) if strict else (value < 0):
        raise ScenarioError(f"{path!r} = {value} must be {'> 0' if strict else '≥ 0'}")
    return float(value)


# -- building ------------------------------------------------------------------------
def parse_scenario(source: str | pathlib.Path | dict, *, dtype=jnp.float64, overrides: dict | None = None,
                   memory_budget=None) -> Scenario:
    """Validate a scenario and build its parameters and initial state.

    Args:
      source: an embedded name (``"sim2"``), a TOML path, or a dict.
      dtype: ``jnp.float64`` (default; needs ``jax_enable_x64``) or ``jnp.float32``.
      overrides: a dict merged over the file (same layout), checked the same way.
      memory_budget: what a simulation of it may hold (bytes, ``"2GiB"``,
        ``math.inf`` for no check); default ``$MRMJAX_MEMORY_BUDGET``, else
        half the available memory (:mod:`mrmjax._budget`). Above it,
        :class:`~mrmjax._budget.BudgetError` before anything compiles.
    """
    from mrmjax import _budget

    require_x64(dtype, ScenarioError, "load_scenario")
    cfg = read_config(source)
    if overrides:
        overrides = copy.deepcopy(overrides)
        _observer_table(overrides)
        _check_keys(overrides, SCHEMA, "")
        if is_law_file(overrides.get("controller")):  # relative to the working directory
            overrides = {**overrides, "controller": law_file_spec(overrides["controller"])}
        cfg = _overlay(cfg, overrides)
    defaults = DEFAULTS
    if _model(cfg) in SERIAL_MODELS:  # the paper arm's defaults are not a serial arm's
        defaults = {**DEFAULTS, "robot": {"gravity": False}}
    elif _model(cfg) == "group":  # each group has its own model
        defaults = {**DEFAULTS, "robot": {}}
    if _kind(cfg) not in (None, "circle"):  # another kind of leader replaces the default circle
        defaults = {**defaults, "leader": {}}
    cfg = _merge(defaults, cfg)
    name = cfg.get("name", pathlib.Path(str(source)).stem if not isinstance(source, dict) else "scenario")

    controller = cfg["controller"]
    if controller not in CONTROLLERS and not is_law_file(controller):
        raise ScenarioError(f"controller = {controller!r} is unknown; choose one of {', '.join(CONTROLLERS)}, or a "
                            "law of your own, 'my_law.py:MyLaw' (relative to the scenario file; docs/laws.md)")
    sign_eps = _positive(cfg["observer"]["sign_eps"], "observer.sign_eps", strict=False)
    observer = cfg["observer"].get("name")
    if observer is not None and observer not in OBSERVERS:
        raise ScenarioError(f"observer = {observer!r} is unknown; choose one of {', '.join(OBSERVERS)}")
    try:
        law = resolve(controller, observer=observer, sign_eps=sign_eps)
    except LawError as err:
        raise ScenarioError(f"controller: {err}") from None
    given = sorted(set(law.initial) - set(INITIAL_VALUES))
    if given:
        raise ScenarioError(f"controller = {controller!r}: {law.name} starts from initial.{given[0]}, which a "
                            f"scenario's [initial] does not give (it gives {', '.join(INITIAL_VALUES)}); start it "
                            "from these, or build its state in Python with mrmjax.initial_state(params, q, qd, "
                            f"{given[0]}=...)")
    horizon = _positive(cfg["horizon"], "horizon", strict=True)
    save_every = _positive(cfg["save_every"], "save_every", strict=True)
    n_save = round(horizon / save_every)
    if abs(n_save * save_every - horizon) > 1e-9 * horizon:
        raise ScenarioError(f"horizon = {horizon} must be a whole multiple of save_every = {save_every}")

    # Graph.
    g = cfg.get("graph")
    if g is None:
        raise ScenarioError("missing table [graph]: give n_agents, edges (or adjacency) and leader_access")
    if "n_agents" not in g:
        raise ScenarioError("graph.n_agents is missing: the number of follower agents")
    n = g["n_agents"]
    if n < 2:
        raise ScenarioError(f"graph.n_agents = {n}: a team needs at least 2 agents")
    budget = _budget.memory_budget(memory_budget)
    _budget.check_team(n, budget, np.dtype(dtype).itemsize)

    # Robot, true parameters per agent.
    r = cfg["robot"]
    init = cfg.get("initial", {})
    if "group" in r:
        robot, a_k, a_d, estimates = _mixed_team(r, n, law, init)
    else:
        robot, a_k, a_d = _robot_rows(r, n, "robot")
        estimates = None
    if "group" in r and "base" in r and any("base" in grp for grp in r["group"]):
        raise ScenarioError("robot.base and robot.group[i].base: give the bases in one place")
    if "group" in r and "base" not in r:
        base = np.zeros((n, robot.n_x))
        for grp, idx in zip(r["group"], robot.agents):
            base[list(idx)] = _array(grp.get("base", [0.0] * robot.n_x), (len(idx), robot.n_x),
                                     f"robot.group[{robot.agents.index(idx) + 1}].base", broadcast_from=(robot.n_x,))
    else:
        base = _array(r.get("base", [0.0] * robot.n_x), (n, robot.n_x), "robot.base", broadcast_from=(robot.n_x,))
    rotation = _base_rotations(r, robot, n)

    # Leader.
    try:
        leader = leader_from_config(cfg["leader"], robot.n_x, horizon=horizon, dtype=dtype)
    except LeaderError as err:  # the task's dimension where the error is about a point's
        raise ScenarioError(f"{err} (a {robot.n_x}-D task)" if err.dimension else str(err)) from None

    # The law's gains, damping.
    gains = {k: _positive(v, f"gains.{k}", strict=False) for k, v in cfg.get("gains", {}).items()}
    try:
        check_gains(law, gains)
    except LawError as err:
        raise ScenarioError(str(err)) from None
    w0 = _positive(cfg["singularity"]["w0"], "singularity.w0", strict=True)
    mu0 = _positive(cfg["singularity"]["mu0"], "singularity.mu0", strict=True)

    # Initial state.
    need = (("q", "qd") if law.drives else ()) + tuple(k for k in ("vhat",) if k in law.initial)
    for key in need:
        if key not in init:
            width = robot.n_x if key == "vhat" else robot.n_q
            raise ScenarioError(f"initial.{key} is missing: give one row per agent, shape ({n}, {width})")
    q0 = [[0.0, math.pi / 2]] * n if robot.n_q == 2 else [[0.0] * robot.n_q] * n
    q = _array(init.get("q", q0), (n, robot.n_q), "initial.q")
    qd = _array(init.get("qd", [[0.0] * robot.n_q] * n), (n, robot.n_q), "initial.qd")
    vhat = _array(init["vhat"], (n, robot.n_x), "initial.vhat") if "vhat" in init else None
    if estimates is not None:
        if any(f"{k}_error" in init for k in ("ahat_k", "ahat_d")):
            raise ScenarioError("initial.ahat_k_error, ahat_d_error: with [[robot.group]] tables each group gives "
                                "its own ahat_k, ahat_d")
        ahat_k, ahat_d = estimates
    else:
        ahat_k = _estimate(init, "ahat_k", a_k, law)
        ahat_d = _estimate(init, "ahat_d", a_d, law)

    integrator = _integrator(cfg["integrator"])
    if cfg["integrator"].get("locate_switches", False) and sign_eps > 0:
        raise ScenarioError(f"integrator.locate_switches = true with observer.sign_eps = {sign_eps}: the smooth sign "
                            "has no switches to locate; drop one of the two")

    tau_max = None
    if "tau_max" in cfg.get("implementation", {}):
        tm = cfg["implementation"]["tau_max"]
        shape = np.shape(tm) if _numbers_only(tm) else None
        tau_max = _array(tm, (n, robot.n_q), "implementation.tau_max",
                         broadcast_from=shape if shape in ((), (robot.n_q,)) else None)
        if np.any(tau_max <= 0):
            raise ScenarioError(f"implementation.tau_max must be > 0 (a limit per joint: a scalar, {robot.n_q} values, "
                                f"or one row of {robot.n_q} per agent), got {tm!r}")

    smp = _implementation(cfg.get("implementation", {}), n, law, horizon, save_every, dtype, robot.n_x)
    _budget.check(_budget.scenario_estimate(
        n=n, robot=robot, controller=law, itemsize=np.dtype(dtype).itemsize, horizon=horizon,
        save_every=save_every, integrator=integrator, tau_max=tau_max is not None, sampling=smp,
        switches=_budget.switch_bound(g, horizon, save_every), budget=budget), budget)
    a, b, times = _graphs(g, n, horizon, save_every)  # after the estimate: a switching sequence grows with the horizon

    as_ = lambda x: jnp.asarray(x, dtype)
    params = Params(
        graph=Graph(as_(a), as_(b)) if times is None else SwitchingGraph(as_(a), as_(b), as_(times)),
        gains=law.gains(gains, dtype),
        leader=leader,
        a_k=as_(a_k), a_d=as_(a_d), base=as_(base), w0=as_(w0), mu0=as_(mu0),
        robot=robot, law=law, tau_max=None if tau_max is None else as_(tau_max),
        sampling=smp, base_rotation=None if rotation is None else as_(rotation))
    state0 = initial_state(params, q, qd, vhat, ahat_k, ahat_d)
    return Scenario(name=name, description=cfg.get("description", ""), horizon=horizon, save_every=save_every,
                    integrator=integrator, params=params, state0=state0, config=cfg)


ROTATION_KEYS = ("base_rpy", "base_yaw")


def _rotation_rows(tab: dict, n_x: int, count: int, where: str) -> np.ndarray | None:
    """``(count, n_x, n_x)`` from a table's ``base_rpy`` (``[r, p, y]``, or one
    row per agent; 3-D tasks) or ``base_yaw`` (a number, or one per agent),
    radians; None where it has neither."""
    if "base_rpy" in tab and "base_yaw" in tab:
        raise ScenarioError(f"{where}.base_rpy and {where}.base_yaw: give the orientation once (base_rpy = "
                            "[roll, pitch, yaw], or base_yaw alone)")
    if "base_rpy" in tab:
        if n_x != 3:
            raise ScenarioError(f"{where}.base_rpy applies to a 3-D task; this one is {n_x}-D, whose arms turn "
                                f"in the plane: give {where}.base_yaw (radians)")
        rpy = _array(tab["base_rpy"], (count, 3), f"{where}.base_rpy", broadcast_from=(3,))
        return robots.rpy_matrix(rpy)
    if "base_yaw" in tab:
        yaw = _array(tab["base_yaw"], (count,), f"{where}.base_yaw", broadcast_from=())
        return robots.yaw_matrix(yaw, n_x)
    return None


def _base_rotations(r: dict, robot, n: int) -> np.ndarray | None:
    """``Params.base_rotation`` (N, n_x, n_x) from ``[robot]`` (or each
    ``[[robot.group]]``)'s ``base_rpy`` / ``base_yaw``, checked against the
    models' gravity (:func:`mrmjax.robots.check_rotation`); None where no
    table turns its arms (the identity)."""
    top = _rotation_rows(r, robot.n_x, n, "robot")
    groups = r.get("group", [])
    if top is not None and any(set(ROTATION_KEYS) & set(g) for g in groups):
        raise ScenarioError("robot.base_rpy/base_yaw and robot.group[i].base_rpy/base_yaw: give the orientations "
                            "in one place")
    rot, where = top, "robot." + next((k for k in ROTATION_KEYS if k in r), "base_rpy")
    if top is None and groups:
        rot = np.broadcast_to(np.eye(robot.n_x), (n, robot.n_x, robot.n_x)).copy()
        found = False
        for gi, (grp, idx) in enumerate(zip(groups, robot.agents)):
            rows = _rotation_rows(grp, robot.n_x, len(idx), f"robot.group[{gi + 1}]")
            if rows is not None:
                rot[list(idx)], found = rows, True
        if not found:
            return None
        where = "robot.group[i].base_rpy/base_yaw"
    if rot is None:
        return None
    try:
        robots.check_rotation(robot, rot, where)
    except robots.PoseError as err:
        raise ScenarioError(str(err)) from None
    return rot


def _implementation(imp: dict, n: int, law, horizon: float, save_every: float, dtype, n_x: int = 2):
    """The :class:`~mrmjax.solvers._sampled.Sampling` of ``[implementation]``, or None
    (no ``control_period``: the continuous model)."""
    keys = sorted(set(imp) - {"tau_max", "control_period"})
    if "control_period" not in imp:
        if keys:
            raise ScenarioError(f"implementation.{keys[0]} applies to a sampled controller: give "
                                "implementation.control_period (seconds), or drop the key")
        return None
    _check_counts(imp, n, n_x, law, horizon, np.dtype(dtype).itemsize)
    try:
        smp = _sampling(n, law, imp["control_period"], **{k: imp[k] for k in keys}, dtype=dtype)
        _sample_grid(horizon, save_every, smp.period, smp.substeps)
    except SamplingError as err:
        raise ScenarioError(str(err)) from None
    return smp


def _largest(value):
    """The largest number in a nested list of numbers (None where there is none)."""
    if isinstance(value, list):
        found = [x for x in map(_largest, value) if x is not None]
        return max(found) if found else None
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _check_counts(imp: dict, n: int, n_x: int, law, horizon: float, itemsize: int) -> None:
    """Before the settings are built: the control samples of the horizon fit
    the sampled rollout's int32 counter, and no delay is longer than the
    horizon (a message that never arrives; the ring buffer holds the longest
    delay + 1 samples, so its size would follow the number typed)."""
    from mrmjax._budget import CARRY_COPIES, INT32_MAX, BudgetError, format_bytes, ring_numbers

    period = imp["control_period"]
    if not (isinstance(period, (int, float)) and not isinstance(period, bool) and math.isfinite(period) and period > 0):
        return  # mrmjax.solvers._sampled.sampling names the key
    samples = horizon / period
    if samples >= INT32_MAX:
        raise BudgetError(f"implementation.control_period = {period:g} s: the horizon ({horizon:g} s) would take "
                          f"{samples:.3g} control samples, more than the sampled rollout counts (2^31 − 1); raise "
                          "implementation.control_period or shorten the horizon")
    for key in ("delay", "leader_delay"):
        longest = _largest(imp.get(key))
        if longest is not None and longest > samples:
            ring = ring_numbers(int(min(longest, 2**62)) + 1, n, n_x, law) * itemsize * CARRY_COPIES
            held = f" (its ring buffer would hold about {format_bytes(ring)})" if key == "delay" else ""
            raise ScenarioError(f"implementation.{key} = {imp[key]!r}: {longest:g} samples is longer than the horizon "
                                f"({horizon:g} s = {samples:.6g} samples of control_period {period:g} s){held}, so no "
                                f"message would arrive before the end; give at most {math.floor(samples + 1e-9)} "
                                "samples (a delay of s seconds is s / control_period samples)")


def _estimate(init: dict, key: str, truth: np.ndarray, law) -> np.ndarray:
    """``initial.<key>`` (a vector shared by every agent, or one row per agent),
    or from ``initial.<key>_error``, relative errors ``e`` with ``â = a (1 + e)``
    (a number for every entry, or one entry per agent: a number or a vector)."""
    n, width = truth.shape
    err_key = f"{key}_error"
    if key in init and err_key in init:
        raise ScenarioError(f"initial: give one of {key} (values) or {err_key} (relative errors), not both")
    if err_key in init:
        e = init[err_key]
        if isinstance(e, list) and len(e) == n:
            e = np.stack([np.broadcast_to(_array(x, () if np.ndim(x) == 0 else (width,), f"initial.{err_key}[{i}]"),
                                          (width,)) for i, x in enumerate(e)])
        elif isinstance(e, list):
            raise ScenarioError(f"initial.{err_key} must be a number or one entry per agent ({n}), got {len(e)} entries")
        e = _array(e, (n, width), f"initial.{err_key}", broadcast_from=())
        if np.any(e <= -1):
            raise ScenarioError(f"initial.{err_key}: a relative error ≤ −1 flips or zeroes the estimate; keep it > −1")
        return truth * (1.0 + e)
    if key not in init and key in law.initial:
        raise ScenarioError(f"initial.{key} is missing: the controller's initial estimate (one vector shared "
                            f"by every agent, or one row per agent), or {err_key} (relative errors from the truth); "
                            f"the paper's are ahat_k = [1.1, 0.9], ahat_d = [4.0, 0.5, 0.5]")
    return _array(init.get(key, truth), (n, width), f"initial.{key}", broadcast_from=(width,))
#: The keys of one graph in ``graph.schedule`` and ``graph.switching.set``
#: (``start``: schedule only); those of :data:`INHERITED` default to ``[graph]``'s.
GRAPH_ENTRY = {"start": _NUM, "edges": _LIST, "adjacency": _LIST, "leader_access": _LIST, "leader_weight": _NUM,
               "directed": _BOOL, "note": _STR}
INHERITED = ("leader_access", "leader_weight", "directed", "allow_indefinite_h")


def _graphs(g: dict, n: int, horizon: float, save_every: float):
    """``(A, b, times)`` of the ``[graph]`` table: one graph, ``(N, N), (N,),
    None``; or with ``schedule`` or ``switching`` (which replace the table's own
    ``edges``/``adjacency``) the sequence in force, ``(K, N, N), (K, N), (K − 1,)``
    switch times, all on the save grid."""
    if "schedule" in g and "switching" in g:
        raise ScenarioError("graph: give one of 'schedule' (graphs with start times) or 'switching' (random), not both")
    if "schedule" not in g and "switching" not in g:
        a, b = _one_graph(g, n, "graph")
        return a, b, None
    key = "schedule" if "schedule" in g else "switching"
    entries = g["schedule"] if key == "schedule" else g["switching"].get("set")
    where = "graph.schedule" if key == "schedule" else "graph.switching.set"
    if not entries or not all(isinstance(e, dict) for e in entries):
        raise ScenarioError(f"{where} must be a non-empty list of graph tables, e.g. "
                            "[{start = 0.0, edges = [[1, 2], [2, 3]], leader_access = [1]}, ...]")
    graphs = []
    for i, e in enumerate(entries):
        at = f"{where}[{i + 1}]"
        _check_keys(e, GRAPH_ENTRY if key == "schedule" else {k: v for k, v in GRAPH_ENTRY.items() if k != "start"},
                    at + ".")
        graphs.append(_one_graph({k: g[k] for k in INHERITED if k in g} | e, n, at))
    grid = lambda t: round(t / save_every)
    on_grid = lambda t: abs(t / save_every - grid(t)) <= 1e-9 * max(1.0, t / save_every)
    if key == "schedule":
        starts = [e.get("start") for e in entries]
        if starts[0] not in (None, 0, 0.0):
            raise ScenarioError(f"graph.schedule[1].start = {starts[0]}: the first graph is in force from t = 0")
        starts[0] = 0.0
        for i, t in enumerate(starts[1:], 2):
            if t is None:
                raise ScenarioError(f"graph.schedule[{i}].start is missing: the time (s) from which it is in force")
            if not on_grid(t):
                raise ScenarioError(f"graph.schedule[{i}].start = {t} is not a multiple of save_every = {save_every}: "
                                    "switch times are save times (the integrators end a step there); use "
                                    f"{grid(t) * save_every:g}, or a finer save_every")
            if not 0 < t < horizon:
                raise ScenarioError(f"graph.schedule[{i}].start = {t} must lie inside (0, horizon = {horizon})")
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ScenarioError(f"graph.schedule starts must increase strictly, got {starts}")
        order, times = list(range(len(graphs))), [grid(t) * save_every for t in starts[1:]]
    else:
        sw = g["switching"]
        if len(graphs) < 2:
            raise ScenarioError("graph.switching.set needs at least 2 graphs to switch among")
        if "dwell" not in sw:
            raise ScenarioError("graph.switching.dwell is missing: the minimum time (s) between switches")
        dwell = _positive(sw["dwell"], "graph.switching.dwell", strict=True)
        if dwell >= horizon:
            raise ScenarioError(f"graph.switching.dwell = {dwell:g} s is not shorter than the horizon ({horizon:g} s): "
                                "no switch would happen; give a dwell below the horizon, or one graph without "
                                "graph.switching")
        order, times = _random_switching(len(graphs), dwell, sw.get("seed", 0), horizon, save_every)
    a = np.stack([graphs[k][0] for k in order])
    b = np.stack([graphs[k][1] for k in order])
    return a, b, np.asarray(times, dtype=np.float64)


def _random_switching(k: int, dwell: float, seed: int, horizon: float, save_every: float):
    """``(order, times)``: graph indices in force and the switch times between
    them, drawn once from ``seed``: the first graph uniform, each dwell time
    uniform on ``[dwell, 2 dwell]`` rounded up to the save grid, each next graph
    uniform among the other ``k − 1``."""
    rng = np.random.default_rng(seed)
    order, times, m, n_int = [int(rng.integers(k))], [], 0, round(horizon / save_every)
    while True:
        m += max(1, math.ceil(rng.uniform(dwell, 2 * dwell) / save_every - 1e-9))  # at least one save interval
        if m >= n_int:
            return order, times
        order.append((order[-1] + 1 + int(rng.integers(k - 1))) % k)
        times.append(m * save_every)


def _one_graph(g: dict, n: int, where: str) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of one graph table (``edges`` or ``adjacency``,
    ``leader_access``, ``leader_weight``, ``directed``, ``allow_indefinite_h``),
    validated; ``where`` names it in errors."""
    if ("edges" in g) == ("adjacency" in g):
        raise ScenarioError(f"{where}: give exactly one of 'edges' (1-based pairs) or 'adjacency' (N×N)")
    directed = g.get("directed", False)
    try:
        if "edges" in g:
            a = from_edges(n, g["edges"], directed=directed)
        else:
            a = _array(g["adjacency"], (n, n), f"{where}.adjacency")
        access = g.get("leader_access")
        if access is None:
            raise ScenarioError(f"{where}.leader_access is missing: list the agents (1-based) that see the leader")
        if not all(isinstance(i, int) and not isinstance(i, bool) for i in access):
            raise ScenarioError(f"{where}.leader_access must list agent numbers (integers 1..{n}), got {access!r}")
        if any(not 1 <= i <= n for i in access):
            raise ScenarioError(f"{where}.leader_access = {access} names an agent outside 1..{n}")
        b = np.zeros(n)
        b[[i - 1 for i in access]] = _positive(g.get("leader_weight", 1.0), f"{where}.leader_weight", strict=True)
        return validate(a, b, allow_indefinite=g.get("allow_indefinite_h", False), directed=directed, where=where)
    except GraphError as err:
        raise ScenarioError(str(err)) from None


def _robot_rows(r: dict, n: int, where: str):
    """``(robot, a_k, a_d)`` of ``n`` agents of the model in table ``r``
    (``where`` names it in errors); the TRUE parameters, one row per agent."""
    if r.get("model") is None:
        raise ScenarioError(f"{where}.model is missing: 'planar2', or a serial arm: {', '.join(SERIAL_MODELS)}")
    if r["model"] in SERIAL_MODELS:
        try:
            robot = serial_robot(r)
        except ScenarioError as err:
            raise ScenarioError(str(err) if where == "robot" else f"{where}: {err}") from None
        if robot.n_d < 1 or robot.n_k < 1:
            raise ScenarioError(f"{where}: the model has no identifiable parameter (n_d = {robot.n_d}, n_k = "
                                f"{robot.n_k}): check the sizes in {where}.table (or the robot file)")
        ak_nom, ad_nom = (np.asarray(x) for x in robot.nominal_params())
        if not (np.all(np.isfinite(ak_nom)) and np.all(np.isfinite(ad_nom))):
            raise ScenarioError(f"{where}: the model's parameters are not finite (NaN or inf): check the sizes in "
                                f"{where}.table (or the robot file): lengths, masses and inertias of a real arm")
        return robot, np.stack([ak_nom] * n), np.stack([ad_nom] * n)
    extra = sorted(set(r) & set(SERIAL_KEYS["dh"] + SERIAL_KEYS["urdf"]) - {"model", "gravity", "g", "base",
                                                                         *ROTATION_KEYS})
    if r["model"] == "planar2" and extra:
        raise ScenarioError(f"{where}.{extra[0]} applies to model = 'dh' or 'urdf', not 'planar2'")
    if not isinstance(r["gravity"], bool):
        raise ScenarioError(f"'{where}.gravity' must be a boolean for model 'planar2', got {r['gravity']!r}")
    try:
        robot = robots.get(r["model"], gravity=r["gravity"], g=float(r["g"]))
    except ValueError as err:
        raise ScenarioError(f"{err}, or a serial arm: {', '.join(SERIAL_MODELS)}") from None
    body = {}
    for key in ("l1", "l2", "m1", "m2", "lg1", "lg2"):
        arr = _array(r[key], (n,), f"{where}.{key}", broadcast_from=())
        if np.any(arr <= 0):
            raise ScenarioError(f"{where}.{key} must be > 0 for every agent, got {arr.tolist()}")
        body[key] = arr
    with np.errstate(over="ignore", invalid="ignore"):
        a_k = np.stack([np.asarray(robot.kinematic_params({k: v[i] for k, v in body.items()})) for i in range(n)])
        a_d = np.stack([np.asarray(robot.dynamic_params({k: v[i] for k, v in body.items()})) for i in range(n)])
    if not (np.all(np.isfinite(a_k)) and np.all(np.isfinite(a_d))):
        raise ScenarioError(f"{where}: l1, l2, m1, m2, lg1, lg2 give parameters that are not finite (a product "
                            "overflows): give the lengths (m) and masses (kg) of a real arm")
    return robot, a_k, a_d


def _mixed_team(r: dict, n: int, law, init: dict):
    """``(MixedTeam, a_k, a_d, (ahat_k, ahat_d))`` from ``[[robot.group]]``
    tables: every agent in exactly one group, one task dimension; the arrays
    are as wide as the widest model, zero-padded."""
    extra = sorted(set(r) - {"group", "base", *ROTATION_KEYS})
    if extra:
        raise ScenarioError(f"robot.{extra[0]}: with [[robot.group]] tables, each group describes its model; "
                            "move the key into the groups (robot.base, base_rpy and base_yaw may stay, for "
                            "every agent)")
    for key in ("ahat_k", "ahat_d"):
        if key in init:
            raise ScenarioError(f"initial.{key}: a mixed team's models have different parameters; give each "
                                f"group's {key} in its [[robot.group]] table")
    groups = r["group"]
    if not groups:
        raise ScenarioError("robot.group is empty: give one [[robot.group]] table per model, with its agents")
    owner, models, agents, rows = {}, [], [], []
    for gi, grp in enumerate(groups):
        where = f"robot.group[{gi + 1}]"
        ids = grp.get("agents")
        if not (isinstance(ids, list) and ids and all(isinstance(i, int) and not isinstance(i, bool) for i in ids)):
            raise ScenarioError(f"{where}.agents must list this model's agents (integers 1..{n}), got {ids!r}")
        for i in ids:
            if not 1 <= i <= n:
                raise ScenarioError(f"{where}.agents names agent {i}, outside 1..{n} (graph.n_agents = {n})")
            if i in owner:
                raise ScenarioError(f"agent {i} is in robot.group[{owner[i] + 1}] and in {where}: "
                                    "give every agent exactly one group")
            owner[i] = gi
        table = {k: v for k, v in grp.items() if k not in ("agents", "ahat_k", "ahat_d", "base", *ROTATION_KEYS)}
        if table.get("model") == "planar2":
            table = _merge({k: v for k, v in DEFAULTS["robot"].items() if k != "base"}, table)
        robot, a_k, a_d = _robot_rows(table, len(ids), where)
        if models and robot.n_x != models[0].n_x:
            raise ScenarioError(f"a team's models must share the task dimension n_x (spec section 9): "
                                f"robot.group[1] has n_x = {models[0].n_x}, {where} has n_x = {robot.n_x}")
        est = []
        for key, width, true in (("ahat_k", robot.n_k, a_k), ("ahat_d", robot.n_d, a_d)):
            if key not in grp and key in law.initial:
                raise ScenarioError(f"{where}.{key} is missing: this model's initial estimate, {width} numbers "
                                    f"(shared by its agents) or one row per agent")
            est.append(_array(grp.get(key, true), (len(ids), width), f"{where}.{key}", broadcast_from=(width,)))
        models.append(robot)
        agents.append(tuple(i - 1 for i in ids))
        rows.append((a_k, a_d, *est))
    missing = sorted(set(range(1, n + 1)) - set(owner))
    if missing:
        raise ScenarioError(f"agents {missing} are in no robot.group: give every agent exactly one group")
    team = robots.MixedTeam(tuple(models), tuple(agents))
    out = []
    for k, width in enumerate((team.n_k, team.n_d, team.n_k, team.n_d)):
        per_agent = [None] * n
        for idx, row in zip(agents, rows):
            for j, i in enumerate(idx):
                per_agent[i] = row[k][j]
        out.append(team.pad(per_agent, width))
    return team, out[0], out[1], (out[2], out[3])


#: The ``[robot] model`` values of a general serial arm (:func:`serial_robot`); ``planar2`` is the paper's arm.
SERIAL_MODELS = ("dh", "urdf", "mjcf")
_COMMON = ("model", "tool", "gravity", "g", "base", "base_rpy", "base_yaw", "parameters", "base_map", "known_zeros", "armature", "friction")
_FILE = ("file", "base_link", "tip_link", "locked", "payload", "allow_outside_limits")
SERIAL_KEYS = {"dh": _COMMON + ("convention", "table"), "urdf": _COMMON + _FILE,
               "mjcf": tuple(k for k in _COMMON if k not in ("armature", "friction")) + _FILE}


def serial_robot(r: dict) -> robots.SerialArm:
    """A :class:`~mrmjax.robots.SerialArm` from a ``[robot]`` table with
    ``model = "dh"`` (``table``, ``convention``) or ``"urdf"``/``"mjcf"``
    (``file``, relative to the scenario file or ``"robot-data:RELATIVE"`` in
    example-robot-data, ``base_link``, ``tip_link``, ``locked`` (a table of
    joint name to value), ``payload``, ``allow_outside_limits``); all take
    ``tool``, ``gravity`` (false, true for ``[0, 0, -g]``, or a 3-vector),
    ``parameters`` (``"base"``/``"full"``), ``base_map`` (rows of ``K``: numbers,
    or tables of parameter name to coefficient), ``known_zeros``, ``armature``,
    ``friction``."""
    model = r["model"]
    allowed = SERIAL_KEYS[model]
    extra = sorted(set(r) - set(allowed))
    if extra:
        raise ScenarioError(f"robot.{extra[0]} does not apply to model = {model!r}; its keys are {', '.join(allowed)}")
    grav = r.get("gravity", False)
    if isinstance(grav, bool):
        grav = [0.0, 0.0, -float(r.get("g", 9.81))] if grav else [0.0, 0.0, 0.0]
    elif "g" in r:
        raise ScenarioError("robot.g applies with gravity = true; with a gravity vector, drop robot.g")
    grav = _array(grav, (3,), "robot.gravity")
    tool = _array(r.get("tool", [0.0, 0.0, 0.0]), (3,), "robot.tool")
    kw = dict(tool=tuple(tool), gravity=tuple(grav), parameters=r.get("parameters", "base"),
              base_map=r.get("base_map"), known_zeros=r.get("known_zeros", False),
              armature=r.get("armature", False), friction=r.get("friction", False))
    if kw["parameters"] not in ("base", "full"):
        raise ScenarioError(f"robot.parameters = {kw['parameters']!r}; use 'base' (minimal set, default) or 'full'")
    _check_serial_numbers(r)
    try:
        if model == "dh":
            if "table" not in r:
                raise ScenarioError("robot.table is missing: one table per joint, e.g. "
                                    "{a = 1.0, alpha = 0.0, d = 0.0, mass = 1.0, com = [0.5, 0, 0]}")
            return robots.from_dh(r["table"], convention=r.get("convention", "standard"), name="robot.table", **kw)
        for key in ("file", "base_link", "tip_link"):
            if key not in r:
                raise ScenarioError(f"robot.{key} is missing: model = {model!r} needs file (relative to the scenario "
                                    "file, or robot-data:RELATIVE in example-robot-data), base_link and tip_link "
                                    "(body names for MJCF)")
        locked = r.get("locked", {})
        if not (isinstance(locked, dict) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                 for v in locked.values())):
            raise ScenarioError(f"robot.locked must be a table of joint name = value (radians, or metres for a "
                                f"prismatic joint), e.g. locked = {{ wrist_1_joint = 0.3 }}; got {locked!r}")
        kw |= dict(locked=locked, payload=r.get("payload", True),
                   allow_outside_limits=r.get("allow_outside_limits", False))
        file = _robot_data.resolve(r["file"])
        if model == "mjcf":
            kw = {k: v for k, v in kw.items() if k not in ("armature", "friction")}
            return robots.from_mjcf(file, r["base_link"], r["tip_link"], **kw)
        return robots.from_urdf(file, r["base_link"], r["tip_link"], **kw)
    except robots.ModelError as err:
        raise ScenarioError(f"robot: {err}") from None
    except np.linalg.LinAlgError as err:  # numbers so large that the base-parameter analysis overflows
        raise ScenarioError(f"robot: the model's base parameters cannot be computed ({err}): check the sizes in "
                            "robot.table (or the robot file): lengths, masses and inertias of a real arm") from None


#: The numeric keys of a DH row (mrmjax.robots.from_dh), and those that hold vectors.
_DH_NUMBERS, _DH_VECTORS = ("a", "alpha", "d", "theta", "mass", "armature", "damping"), ("com", "inertia")


def _check_serial_numbers(r: dict) -> None:
    """The numbers of a DH table and of ``base_map`` are numbers (the robot
    model converts them with ``float``/``np.asarray`` and would raise
    TypeError on a list, a string or a ragged row)."""
    num = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
    for i, row in enumerate(r.get("table", []) if r["model"] == "dh" else []):
        if not isinstance(row, dict):
            continue  # the model names the row
        for key in _DH_NUMBERS:
            if key in row and not num(row[key]):
                raise ScenarioError(f"robot.table[{i + 1}].{key} must be a number, got {row[key]!r}")
        vec = lambda v, k: isinstance(v, list) and len(v) == k and all(map(num, v))
        shapes = {"com": lambda v: vec(v, 3), "inertia": lambda v: vec(v, 6) or (
            isinstance(v, list) and len(v) == 3 and all(vec(x, 3) for x in v))}
        for key in _DH_VECTORS:
            if key in row and not shapes[key](row[key]):
                raise ScenarioError(f"robot.table[{i + 1}].{key} must be numbers ({'3' if key == 'com' else '6, or 3 × 3'}), "
                                    f"got {row[key]!r}")
    bm = r.get("base_map")
    if bm is None:
        return
    rows_ok = isinstance(bm, list) and bm and (
        all(isinstance(row, list) and row and all(map(num, row)) for row in bm) and len({len(row) for row in bm}) == 1
        or all(isinstance(row, dict) and all(isinstance(k, str) and num(v) for k, v in row.items()) for row in bm))
    if not rows_ok:
        raise ScenarioError(f"robot.base_map must be rows of K: every row the same number of numbers, or every row a "
                            f"table of parameter name to coefficient, got {bm!r}")


def _integrator(c: dict) -> RK4 | Adaptive:
    method = c.get("method", "adaptive")
    if method == "adaptive":
        allowed = {"method", "rtol", "atol", "safety", "h_max", "h_min", "n_power", "n_power_init", "max_steps",
                   "locate_switches", "h_switch_min"}
        cls = Adaptive
    elif method == "rk4":
        allowed = {"method", "dt", "schedule", "checkpoint", "locate_switches"}
        cls = RK4
    else:
        raise ScenarioError(f"integrator.method = {method!r} is unknown; use 'adaptive' or 'rk4'")
    extra = set(c) - allowed
    if extra:
        raise ScenarioError(f"integrator.{sorted(extra)[0]} does not apply to method {method!r}; "
                            f"its keys are {', '.join(sorted(allowed - {'method'}))}")
    kw = {k: v for k, v in c.items() if k != "method"}
    for k in ("rtol", "atol", "safety", "h_max", "h_min", "h_switch_min", "dt"):
        if k in kw:
            kw[k] = _positive(kw[k], f"integrator.{k}", strict=True)
    for k in ("n_power", "n_power_init", "max_steps"):
        if k in kw and kw[k] < 1:
            raise ScenarioError(f"integrator.{k} = {kw[k]} must be ≥ 1")
    if kw.get("safety", 0.5) > 1.0:
        raise ScenarioError(f"integrator.safety = {kw['safety']} must be ≤ 1 (a fraction of the stability limit)")
    if method == "adaptive" and kw.get("h_min", Adaptive.h_min) >= kw.get("h_max", Adaptive.h_max):
        raise ScenarioError("integrator.h_min must be below integrator.h_max")
    if "schedule" in kw:
        sched = kw["schedule"]
        try:
            pairs = tuple((float(t), float(h)) for t, h in sched)
        except (TypeError, ValueError):
            raise ScenarioError(f"integrator.schedule must be [[t_end, dt], ...], got {sched!r}") from None
        for t, h in pairs:
            if not (t > 0 and h > 0 and math.isfinite(t) and math.isfinite(h)):
                raise ScenarioError(f"integrator.schedule entry [{t}, {h}]: t_end and dt must be finite and > 0")
        if any(b[0] <= a[0] for a, b in zip(pairs, pairs[1:])):
            raise ScenarioError(f"integrator.schedule must be in strictly increasing t_end, got {[list(p) for p in pairs]}: "
                                "sort the segments by their end time and merge any two that end together")
        kw["schedule"] = pairs
    return cls(**kw)


def load_scenario(source, **kw) -> Scenario:
    """Alias of :func:`parse_scenario`."""
    return parse_scenario(source, **kw)
