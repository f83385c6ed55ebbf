"""Sweep files: a TOML description of a scenario distribution, validated eagerly.

Every key is checked against :data:`SCHEMA` before anything is traced or
compiled; a bad entry raises :class:`SweepError` naming it and saying how to
mend it. A gain (and every other drawn quantity) is either a number (fixed) or
a two-element ``[low, high]`` (uniform per scenario); an ``[implementation]``
entry may also be ``{choice = [...]}`` or ``{log_uniform = [low, high]}``
(:mod:`mrmjax.sweep._implementation`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import pathlib
import tomllib
from typing import Any

import numpy as np

from mrmjax import SERIAL_MODELS, Circle, LeaderError, ScenarioError, leader_from_config, read_config, serial_robot
from mrmjax._config import ANY as _ANY, BOOL as _BOOL, INT as _INT, INTS as _INTS, LIST as _LIST, NUM as _NUM, RANGES as _RANGES, STR as _STR
from mrmjax._config import check_keys, is_int as _is_int, is_number as _is_num, merge as _merge, require_x64
from mrmjax._budget import BudgetError
from mrmjax.sweep._errors import SweepError  # re-exported
from mrmjax.laws import DEFAULT_CONTROLLER, LawError, driving_controllers, is_law_file, law_file_spec, resolve
from mrmjax.robots import PlanarTwoLink

FAMILIES = ("random", "geometric", "ring", "path", "star", "complete")

SCHEMA: dict[str, Any] = {
    "name": _STR, "description": _STR, "seed": _INT, "n_scenarios": _INT, "chunk_size": _INT, "device_batch": _INT,
    "n_agents": _INTS, "controller": _STR, "horizon": _NUM, "save_every": _NUM,
    "settle_threshold": _NUM, "diverged_error": _NUM, "distributed": _BOOL,
    "integrator": {"dt": _NUM, "schedule": _LIST, "locate_switches": _BOOL},
    "graph": {"families": _LIST, "edge_probability": _NUM, "geometric_radius": _NUM, "leader_count": _INTS, "leader_probability": _NUM,
              "leader_weight": _NUM, "max_tries": _INT,
              # a switching sequence of graphs per scenario (not in DEFAULTS: without it one graph)
              "sequence": _ANY},
    # A serial arm's sweep takes any leader kind of mrmjax.leader_from_config; the planar arm's, the circle.
    "leader": {"kind": _STR, "center": _LIST, "radius": _NUM, "omega": _ANY, "phase": _ANY, "normal": _LIST,
               "axes": _LIST, "rise": _NUM, "amplitude": _LIST, "offset": _LIST, "points": _LIST, "times": _LIST,
               "period": _NUM, "closed": _BOOL},
    "robot": {"l1": _NUM, "l2": _NUM, "m1": _NUM, "m2": _NUM, "lg1": _NUM, "lg2": _NUM,
              "length_spread": _NUM, "mass_spread": _NUM,
              # any serial arm: a scenario's [robot] keys (model = "dh", "urdf", "mjcf"), or a scenario's robot
              "scenario": _STR, "model": _STR, "convention": _STR, "table": _LIST, "file": _STR, "base_link": _STR,
              "tip_link": _STR, "tool": _LIST, "gravity": _ANY, "g": _NUM, "parameters": _STR, "base_map": _LIST,
              "known_zeros": _BOOL, "armature": _BOOL, "friction": _BOOL},
    "initial": {"task_radius": _NUM, "min_abs_sin_q2": _NUM, "qd_max": _NUM, "vhat_spread": _NUM,
                "ahat_k_error": _NUM, "ahat_d_error": _NUM, "max_tries": _INT,
                "q": _LIST, "q_spread": _NUM, "min_abs_det_j": _NUM},  # q, q_spread, min_abs_det_j: a serial arm's
    "gains": _RANGES,  # the law's gains (checked against law.gain_names in parse_sweep)
    "singularity": {"w0": _NUM, "mu0": _NUM},
    "observer": {"name": _STR, "sign_eps": _NUM},  # observer = "NAME" is read as [observer] name = "NAME"
    "trajectories": {"indices": _LIST, "every": _NUM},
    # A digital controller on a network, drawn per scenario (mrmjax.sweep._implementation; not in DEFAULTS:
    # without it the continuous model).
    "implementation": _ANY,
}

#: What a sweep file may omit: the paper's arm, leader and gains (spec section 8); of
#: ``gains``, only the sweep's law's are used (``resolve(controller).gain_names``).
DEFAULTS: dict[str, Any] = {
    "name": "sweep", "description": "", "seed": 0, "chunk_size": 128, "device_batch": 32,
    "controller": DEFAULT_CONTROLLER,
    "horizon": 20.0, "save_every": 0.01, "settle_threshold": 1e-2, "diverged_error": 10.0, "distributed": False,
    "integrator": {"dt": 1e-3, "schedule": [], "locate_switches": False},
    "graph": {"families": ["random"], "edge_probability": 0.5, "geometric_radius": 0.5, "leader_count": [1, 1], "leader_weight": 1.0,
              "max_tries": 64},
    "leader": {"center": [1.0, 1.0], "radius": 0.5, "omega": 1.0, "phase": 0.0},
    "robot": {"l1": 1.0, "l2": 1.2, "m1": 1.0, "m2": 1.0, "lg1": 0.5, "lg2": 0.6,
              "length_spread": 0.0, "mass_spread": 0.0},
    "initial": {"task_radius": 0.3, "min_abs_sin_q2": 0.3, "qd_max": 0.0, "vhat_spread": 0.0,
                "ahat_k_error": 0.0, "ahat_d_error": 0.0, "max_tries": 64},
    "gains": {"k1": 2.0, "k2": 8.0, "k3": 5.0, "k4": 5.0, "k5": 10.0, "k6": 10.0, "alpha": 20.0,
              "gamma1": 3.0, "gamma2": 0.05, "gamma3": 1.0, "gamma4": 1.0, "lambda1": 10.0},
    "singularity": {"w0": 0.5, "mu0": 0.3},
    "observer": {"sign_eps": 0.0},
    "trajectories": {"indices": [], "every": 0.1},
}


@dataclasses.dataclass(frozen=True, eq=False)
class SweepSpec:
    """A validated sweep: the merged configuration and what the runner needs.

    Attributes:
      config: the merged, checked dictionary (defaults filled in).
      sizes: the team sizes, one group of scenarios per size.
      per_size: scenarios per team size (``n_scenarios / len(sizes)``).
      gains: ``{name: (low, high)}`` of each of the law's gains; ``low == high``
        for a fixed gain.
      digest: SHA-256 of the canonical configuration (a resume must match it).
      robot: the team's robot model, built once at parse time (the paper's
        planar arm, whose bodies are then drawn in closed form, or a serial arm).
      leader: the leader's trajectory (the planar arm's circle, with NumPy
        leaves so that parsing touches no device, or a serial arm's leader).
      implementation: the parsed ``[implementation]``, or None.
    """

    config: dict
    sizes: tuple[int, ...]
    per_size: int
    gains: dict
    digest: str
    robot: Any = None
    leader: Any = None
    implementation: Any = None

    @property
    def sampled(self) -> bool:
        """Whether the scenarios run as a digital controller (``[implementation]``)."""
        return self.implementation is not None

    @property
    def serial(self) -> bool:
        """Whether the team is of a serial arm rather than the paper's planar
        arm (whose bodies are drawn in closed form)."""
        return not isinstance(self.robot, PlanarTwoLink)

    @property
    def n_scenarios(self) -> int:
        return self.per_size * len(self.sizes)

    @property
    def chunk_size(self) -> int:
        return self.config["chunk_size"]

    @property
    def device_batch(self) -> int:
        return self.config["device_batch"]

    def __getitem__(self, key):
        return self.config[key]

    # Hashable by content, so compiled programs can be cached per spec.
    def __hash__(self) -> int:
        return hash(self.digest)

    def __eq__(self, other) -> bool:
        return isinstance(other, SweepSpec) and other.digest == self.digest


def _check_keys(cfg: dict, schema: dict, prefix: str) -> None:
    check_keys(cfg, schema, SweepError, prefix)


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise SweepError(msg)


def read_sweep(source: str | pathlib.Path | dict) -> dict:
    """The raw dict of a sweep file (TOML path or dict), keys checked."""
    if isinstance(source, dict):
        cfg = copy.deepcopy(source)
    else:
        p = pathlib.Path(source)
        _require(p.is_file(), f"sweep file {str(source)!r} does not exist")
        try:
            cfg = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as err:
            raise SweepError(f"{p}: not valid TOML: {err}") from None
    if isinstance(cfg.get("observer"), str):  # the estimator's name (mrmjax.laws.OBSERVERS)
        cfg["observer"] = {"name": cfg["observer"]}
    _check_keys(cfg, SCHEMA, "")
    if is_law_file(cfg.get("controller")):  # relative to the sweep file; absolute, so every process finds it
        cfg["controller"] = law_file_spec(cfg["controller"], None if isinstance(source, dict) else
                                          pathlib.Path(source).resolve().parent)
    return cfg


def parse_sweep(source: str | pathlib.Path | dict, *, memory_budget=None, devices: int = 1) -> SweepSpec:
    """Validate a sweep file (path or dict) and return its :class:`SweepSpec`.

    Raises :class:`SweepError` for an unknown key, a wrong type, a negative
    gain, a team of fewer than 2 agents, an empty leader-access set, and every
    other entry the runner could not honour; :class:`SweepBudgetError` (a
    :class:`SweepError` and a :class:`~mrmjax._budget.BudgetError`) when a
    chunk's estimated memory, ``device_batch`` scenarios on each of ``devices``
    sharing this host's memory, is above ``memory_budget`` (as
    :func:`mrmjax.load_scenario`'s; :func:`memory_estimate`).
    """
    require_x64("float64", SweepError, "parse_sweep (sweeps run in float64)")
    raw = read_sweep(source)
    _require("n_scenarios" in raw, "n_scenarios is missing: how many scenarios to draw")
    _require("n_agents" in raw, "n_agents is missing: the team size, or a list of sizes (one group each)")
    serial = _serial_defaults(raw, source)
    cfg = _merge(DEFAULTS if serial is None else serial, raw)

    sizes = cfg["n_agents"] if isinstance(cfg["n_agents"], list) else [cfg["n_agents"]]
    for n in sizes:
        _require(n >= 2, f"n_agents = {cfg['n_agents']}: a team needs at least 2 agents (got {n})")
    _require(len(set(sizes)) == len(sizes), f"n_agents = {sizes} lists a size twice")
    _require(cfg["n_scenarios"] >= 1, f"n_scenarios = {cfg['n_scenarios']} must be ≥ 1")
    _require(cfg["n_scenarios"] % len(sizes) == 0,
             f"n_scenarios = {cfg['n_scenarios']} must divide evenly over the {len(sizes)} team sizes {sizes}")
    _require(cfg["chunk_size"] >= 1, f"chunk_size = {cfg['chunk_size']} must be ≥ 1")
    _require(cfg["device_batch"] >= 1 and cfg["chunk_size"] % cfg["device_batch"] == 0,
             f"device_batch = {cfg['device_batch']} must be ≥ 1 and divide chunk_size = {cfg['chunk_size']}")
    _require(cfg["seed"] >= 0, f"seed = {cfg['seed']} must be ≥ 0")
    try:
        law = resolve(cfg["controller"], observer=cfg["observer"].get("name"))
    except LawError as err:
        raise SweepError(f"controller: {err}" if is_law_file(cfg["controller"]) else str(err)) from None
    _require(law.drives, f"controller = {cfg['controller']!r}: a sweep runs a closed loop; choose a law that "
             f"commands a torque (known: {', '.join(driving_controllers())})")
    for key in ("horizon", "save_every", "settle_threshold", "diverged_error"):
        _require(cfg[key] > 0, f"{key} = {cfg[key]} must be > 0")
    n_save = round(cfg["horizon"] / cfg["save_every"])
    _require(n_save >= 1 and abs(n_save * cfg["save_every"] - cfg["horizon"]) <= 1e-9 * cfg["horizon"],
             f"horizon = {cfg['horizon']} must be a whole multiple of save_every = {cfg['save_every']}")

    it = cfg["integrator"]
    _require(it["dt"] > 0, f"integrator.dt = {it['dt']} must be > 0")
    try:
        sched = [(float(t), float(h)) for t, h in it["schedule"]]
    except (TypeError, ValueError):
        raise SweepError(f"integrator.schedule must be [[t_end, dt], ...], got {it['schedule']!r}") from None
    for t, h in sched:
        _require(t > 0 and h > 0, f"integrator.schedule entry [{t}, {h}]: t_end and dt must be > 0")
    _require(all(b[0] > a[0] for a, b in zip(sched, sched[1:])),
             f"integrator.schedule must be in strictly increasing t_end, got {[list(p) for p in sched]}: "
             "sort the segments by their end time and merge any two that end together")
    it["schedule"] = [list(p) for p in sched]

    g = cfg["graph"]
    _require(len(g["families"]) > 0, f"graph.families is empty; choose from {', '.join(FAMILIES)}")
    for fam in g["families"]:
        _require(fam in FAMILIES, f"graph.families entry {fam!r} is unknown; choose from {', '.join(FAMILIES)}")
    _require(0 < g["edge_probability"] <= 1, f"graph.edge_probability = {g['edge_probability']} must be in (0, 1]")
    _require(0 < g["geometric_radius"] <= math.sqrt(2),
             f"graph.geometric_radius = {g['geometric_radius']} must be in (0, √2] (agents live in the unit square)")
    _require(g["leader_weight"] > 0, f"graph.leader_weight = {g['leader_weight']} must be > 0")
    _require(g["max_tries"] >= 1, f"graph.max_tries = {g['max_tries']} must be ≥ 1")
    if "leader_probability" in raw.get("graph", {}):
        _require("leader_count" not in raw["graph"], "graph: give one of leader_count or leader_probability, not both")
        g.pop("leader_count")
        p = g["leader_probability"]
        _require(0 < p <= 1, f"graph.leader_probability = {p}: must be in (0, 1]; 0 would leave the leader set empty "
                 "(H = L is singular, Lemma 2)")
    else:
        lc = g["leader_count"]
        lo, hi = (lc, lc) if isinstance(lc, int) else (tuple(lc) if len(lc) == 2 else (None, None))
        _require(lo is not None, f"graph.leader_count = {lc} must be a count or [low, high]")
        _require(lo >= 1, f"graph.leader_count = {lc}: the leader-access set would be empty; every scenario needs "
                 "at least 1 leader-connected agent (H = L is singular otherwise, Lemma 2)")
        _require(lo <= hi, f"graph.leader_count = {lc}: low must be ≤ high")
        _require(hi <= min(sizes), f"graph.leader_count = {lc} exceeds the smallest team ({min(sizes)} agents)")
        g["leader_count"] = [lo, hi]

    if "sequence" in g:
        seq = g["sequence"]
        _require(isinstance(seq, dict) and set(seq) == {"graphs", "dwell"},
                 f"graph.sequence = {seq!r} must be {{graphs = K, dwell = d or [low, high]}}: K ≥ 2 graphs drawn "
                 "as the first, each in force for a dwell time (s) drawn uniformly and rounded up to the save grid")
        _require(_is_int(seq["graphs"]) and seq["graphs"] >= 2,
                 f"graph.sequence.graphs = {seq['graphs']!r} must be an integer ≥ 2 (the graphs of the sequence)")
        dw = seq["dwell"]
        lo, hi = (dw, dw) if _is_num(dw) else (tuple(dw) if isinstance(dw, list) and len(dw) == 2
                                               and all(map(_is_num, dw)) else (None, None))
        _require(lo is not None and 0 < lo <= hi and math.isfinite(hi),
                 f"graph.sequence.dwell = {dw!r} must be a number of seconds > 0 or [low, high] with 0 < low ≤ high")
        seq["dwell"] = [float(lo), float(hi)]

    if serial is None:
        robot, leader = _check_planar(cfg)
    else:
        robot, leader = _check_serial(cfg, raw)

    ini = cfg["initial"]
    for key in ("qd_max", "vhat_spread"):
        _require(ini[key] >= 0, f"initial.{key} = {ini[key]} must be ≥ 0")
    for key in ("ahat_k_error", "ahat_d_error"):
        _require(0 <= ini[key] < 1, f"initial.{key} = {ini[key]} must be in [0, 1) (a relative half-width)")
    _require(ini["max_tries"] >= 1, f"initial.max_tries = {ini['max_tries']} must be ≥ 1")

    gains = {}
    foreign = [k for k in raw.get("gains", {}) if k not in law.gain_names]
    _require(not foreign, f"gains.{foreign[0] if foreign else ''}: {law.name} has no such gain; its gains are "
             f"{', '.join(law.gain_names)}")
    cfg["gains"] = {**{k: v for k, v in law.default_gains.items() if k not in cfg["gains"]}, **cfg["gains"]}
    for k, v in cfg["gains"].items():
        if k not in law.gain_names:  # a default of another law
            continue
        lo, hi = (v, v) if _is_num(v) else tuple(v)
        _require(lo >= 0 and hi >= 0, f"gains.{k} = {v} is negative; gains must be ≥ 0")
        _require(lo <= hi, f"gains.{k} = {v}: low must be ≤ high")
        gains[k] = (float(lo), float(hi))
    for k, v in law.default_gains.items():  # a law of one's own may give defaults for its gains
        gains.setdefault(k, (float(v), float(v)))
    missing = [k for k in law.gain_names if k not in gains]
    _require(not missing, f"gains.{missing[0] if missing else ''} is missing: {law.name}'s gains are "
             f"{', '.join(law.gain_names)}, and the defaults give no value for it")
    for key in ("w0", "mu0"):
        _require(cfg["singularity"][key] > 0, f"singularity.{key} = {cfg['singularity'][key]} must be > 0")
    _require(cfg["observer"]["sign_eps"] >= 0, f"observer.sign_eps = {cfg['observer']['sign_eps']} must be ≥ 0")
    _require(not (it["locate_switches"] and cfg["observer"]["sign_eps"] > 0),
             f"integrator.locate_switches = true with observer.sign_eps = {cfg['observer']['sign_eps']}: the smooth "
             "sign has no switches to locate; drop one of the two")

    tr = cfg["trajectories"]
    for i in tr["indices"]:
        _require(_is_int(i) and 0 <= i < cfg["n_scenarios"],
                 f"trajectories.indices entry {i!r} must be a scenario index in 0..{cfg['n_scenarios'] - 1}")
    k = round(tr["every"] / cfg["save_every"])
    _require(k >= 1 and abs(k * cfg["save_every"] - tr["every"]) <= 1e-9 * tr["every"],
             f"trajectories.every = {tr['every']} must be a whole multiple of save_every = {cfg['save_every']}")
    tr["indices"] = sorted(set(tr["indices"]))
    impl = None
    if "implementation" in cfg:
        from mrmjax.sweep._implementation import parse as _parse_implementation
        impl = _parse_implementation(cfg, raw)

    _check_memory(cfg, sizes, robot, impl, memory_budget, devices)

    # A key added after sweeps were run counts in the digest only when set
    # off its default, so those sweeps still resume.
    hashed = copy.deepcopy(cfg)
    hashed["distributed"] = False  # how the sweep is launched, not what it computes: one digest either way
    if not hashed["integrator"]["locate_switches"]:
        del hashed["integrator"]["locate_switches"]
    canon = json.dumps(hashed, sort_keys=True, separators=(",", ":"))
    return SweepSpec(config=cfg, sizes=tuple(sizes), per_size=cfg["n_scenarios"] // len(sizes), gains=gains,
                     digest=hashlib.sha256(canon.encode()).hexdigest(), robot=robot, leader=leader,
                     implementation=impl)


class SweepBudgetError(SweepError, BudgetError):
    """A sweep whose estimated memory (:func:`memory_estimate`) is above the
    budget, or whose counts are beyond what a run holds."""


def memory_estimate(cfg: dict, sizes, robot, impl, devices: int = 1):
    """The :class:`~mrmjax._budget.Estimate` of a sweep's largest team: the
    batch in flight (``device_batch`` per device) times one scenario's saved
    tracking records (3 N numbers a save, :func:`mrmjax.sweep.tracking_save`),
    state, graph sequence and delay ring buffers; a saved trajectory
    (``trajectories.indices``, one at a time, full records before decimation);
    the step or tick index."""
    from mrmjax import _budget as B

    n = max(sizes)
    n_x, n_q, n_d, n_k = (2, 2, 3, 2) if robot is None else (robot.n_x, robot.n_q, robot.n_d, robot.n_k)
    batch = cfg["device_batch"] * max(1, devices)
    horizon, save_every = float(cfg["horizon"]), float(cfg["save_every"])
    saves = round(horizon / save_every) + 1
    per_save = batch * 3 * n * 8 * B.OUTPUT_COPIES
    parts = [(f"tracking records {batch} scenarios × {saves:.4g} saves × {3 * n * 8} B × {B.OUTPUT_COPIES}",
              float(saves) * per_save, ""),
             (f"states of {batch} scenarios", batch * B.state_numbers(n, n_x, n_q, n_d, n_k) * 8 * B.CARRY_COPIES,
              "a smaller device_batch")]
    chunks = math.ceil(cfg["n_scenarios"] / cfg["chunk_size"])
    parts.append((f"chunk plan ({chunks:.3g} chunks)", float(chunks) * _CHUNK_ENTRY_BYTES,
                  "fewer n_scenarios or a larger chunk_size"))
    if cfg["trajectories"]["indices"]:
        rec = B.record_numbers(n, n_x, n_q, n_d, n_k, False) * 8
        parts.append((f"a saved trajectory {saves:.4g} saves × {B.format_bytes(rec)}", float(saves) * rec * 2,
                      "raise save_every, shorten the horizon, or list no trajectories.indices"))
    seq = cfg["graph"].get("sequence")
    if seq:
        parts.append((f"graph sequences of {seq['graphs']} graphs", float(batch) * seq["graphs"] * (n * n + n + 1) * 8,
                      "fewer graph.sequence.graphs or a smaller device_batch"))
    if impl is not None:
        buffer = impl["dists"]["delay"].high + 1 if "delay" in impl["dists"] else 1
        ring = B.ring_numbers(buffer, n, n_x, cfg["controller"]) * 8 * B.CARRY_COPIES
        parts.append((f"delay ring buffers ({buffer} samples) of {batch} scenarios", float(batch) * ring,
                      "a shorter implementation.delay or a smaller device_batch"))
        ticks = horizon / impl["plant_step"]
        parts.append((f"tick index ({ticks:.3g} plant steps)", ticks * 4, "raise implementation.plant_step"))
    else:
        dt = min([cfg["integrator"]["dt"]] + [h for _, h in cfg["integrator"]["schedule"]])
        per = max(1, math.ceil(save_every / dt - 1e-9))
        parts.append((f"RK4 step index ({per:.3g} steps per save)", float(per) * 8, "raise integrator.dt"))
    parts[0] = (parts[0][0], parts[0][1], B.save_fix(horizon, save_every, per_save, sum(p[1] for p in parts[1:]),
                                                     None) + ", or a smaller device_batch")
    return B.Estimate(f"sweep (N = {n}, device_batch {cfg['device_batch']} × {max(1, devices)} devices)", tuple(parts))


#: What one chunk's entry costs in the plan and the manifest (Python dicts and JSON), about.
_CHUNK_ENTRY_BYTES = 1000


def _check_memory(cfg: dict, sizes, robot, impl, memory_budget, devices: int) -> None:
    """Counts a run cannot hold (a delay longer than the horizon, more plant
    ticks than an int32 counts), then :func:`memory_estimate` within the budget."""
    from mrmjax import _budget as B

    error = SweepBudgetError
    if impl is not None:
        ticks = float(cfg["horizon"]) / impl["plant_step"]
        B.check_count(ticks, B.INT32_MAX - 1, f"implementation.plant_step = {impl['plant_step']:g} s: the horizon "
                      f"({cfg['horizon']:g} s) would take {ticks:.3g} plant steps, more than the sampled rollout "
                      "counts (2^31 − 1); raise implementation.plant_step or shorten the horizon", error)
        most = ticks / min(impl["dists"]["control_period"].values)  # samples of the shortest period
        for key in ("delay", "leader_delay"):
            if key in impl["dists"] and impl["dists"][key].high > most:
                raise SweepError(f"implementation.{key}: {impl['dists'][key].high:g} samples is longer than the "
                                 f"horizon ({most:.6g} samples at the shortest control period), so no message would "
                                 f"arrive before the end; give at most {math.floor(most + 1e-9)} samples")
    seq = cfg["graph"].get("sequence")
    if seq and seq["dwell"][0] >= cfg["horizon"]:
        raise SweepError(f"graph.sequence.dwell = {seq['dwell']}: the shortest dwell is not shorter than the horizon "
                         f"({cfg['horizon']:g} s), so no switch would happen; give dwells below the horizon")
    B.check(memory_estimate(cfg, sizes, robot, impl, devices), B.memory_budget(memory_budget), error)


def _check_planar(cfg: dict):
    """The paper's arm: bodies, spreads, the circle inside every arm's reach;
    ``(robot, leader)``: the arm without gravity and its circle."""
    lead = cfg["leader"]
    _require(set(lead) <= {"kind", "center", "radius", "omega", "phase"} and lead.get("kind", "circle") == "circle",
             f"leader: the planar arm's sweeps take a circle (center, radius, omega, phase), got keys "
             f"{', '.join(sorted(lead))}; other leaders are offered for serial arms (robot.model or robot.scenario)")
    _require(len(lead["center"]) == 2 and all(map(_is_num, lead["center"])), "leader.center must be [x, y]")
    _require(lead["radius"] >= 0, f"leader.radius = {lead['radius']} must be ≥ 0")
    _require(_is_num(lead["omega"]) and _is_num(lead["phase"]), "leader.omega and leader.phase must be numbers")
    r = cfg["robot"]
    for key in ("l1", "l2", "m1", "m2", "lg1", "lg2"):
        _require(r[key] > 0, f"robot.{key} = {r[key]} must be > 0")
    for key in ("length_spread", "mass_spread"):
        _require(0 <= r[key] < 1, f"robot.{key} = {r[key]} must be in [0, 1) (a relative half-width)")
    # The leader's circle must stay inside every arm's annulus |l1 - l2| ≤ ρ ≤ l1 + l2.
    rho = math.hypot(*lead["center"])
    s = r["length_spread"]
    outer = (r["l1"] + r["l2"]) * (1 - s)
    inner = max(r["l1"] * (1 + s) - r["l2"] * (1 - s), r["l2"] * (1 + s) - r["l1"] * (1 - s), 0.0)
    _require(rho + lead["radius"] <= outer and rho - lead["radius"] >= inner,
             f"the leader's circle (|center| = {rho:.3g}, radius {lead['radius']}) leaves the workspace of some arm "
             f"({inner:.3g} ≤ ρ ≤ {outer:.3g} with robot.length_spread = {s}); move leader.center or shrink the spread")
    ini = cfg["initial"]
    _require(ini["task_radius"] > 0, f"initial.task_radius = {ini['task_radius']} must be > 0")
    _require(0 <= ini["min_abs_sin_q2"] < 1, f"initial.min_abs_sin_q2 = {ini['min_abs_sin_q2']} must be in [0, 1)")
    circle = Circle(*(np.asarray(lead[k], np.float64) for k in ("center", "radius", "omega", "phase")))
    return PlanarTwoLink(gravity=False), circle


#: The planar arm's keys, which a serial arm's sweep rejects.
_PLANAR_ONLY = {"robot": ("l1", "l2", "m1", "m2", "lg1", "lg2", "length_spread"),
                "initial": ("task_radius", "min_abs_sin_q2")}


def _serial_defaults(raw: dict, source) -> dict | None:
    """For a serial arm's sweep (``robot.model`` other than ``planar2``, or
    ``robot.scenario``), the defaults it merges over: :data:`DEFAULTS` without
    the planar arm's robot and postures (and without its circle when the file's
    leader is of another kind), and, with ``robot.scenario``, that scenario's
    ``[robot]``, ``[leader]``, ``[singularity]`` and ``[gains]``, and the mean of
    its initial postures as ``initial.q``. None for the planar arm."""
    r = raw.get("robot", {})
    if "scenario" not in r and r.get("model", "planar2") == "planar2":
        return None
    base = copy.deepcopy(DEFAULTS)
    base["robot"] = {"mass_spread": 0.0}
    base["initial"] = {k: v for k, v in base["initial"].items() if k not in _PLANAR_ONLY["initial"]}
    base["initial"].update(q_spread=0.0, min_abs_det_j=0.0)
    if "scenario" in r:
        _require("model" not in r, "robot: give one of scenario (a scenario's robot) or model, not both")
        where = r["scenario"]
        if not isinstance(source, dict):
            sibling = pathlib.Path(source).parent / where
            where = str(sibling) if sibling.is_file() else where
        try:
            sc = read_config(where)
        except ScenarioError as err:
            raise SweepError(f"robot.scenario: {err}") from None
        _require(sc.get("robot", {}).get("model", "planar2") != "planar2",
                 f"robot.scenario = {r['scenario']!r} has the planar arm; give its keys (l1, l2, ...) instead")
        base["robot"].update(sc["robot"])
        for key in ("leader", "singularity", "gains"):
            if key in sc:
                base[key] = _merge(base[key], sc[key]) if key != "leader" else sc[key]
        if "q" in sc.get("initial", {}):
            base["initial"]["q"] = [sum(col) / len(col) for col in zip(*sc["initial"]["q"])]
    if raw.get("leader", {}).get("kind", "circle") != base["leader"].get("kind", "circle"):
        base["leader"] = {}
    return base


def _check_serial(cfg: dict, raw: dict):
    """A serial arm's sweep: its robot (built once here, with every check of a
    scenario's ``[robot]``), its leader, its postures; ``(robot, leader)``."""
    for table, keys in _PLANAR_ONLY.items():
        for key in keys:
            _require(key not in raw.get(table, {}), f"{table}.{key} applies to the planar arm; a serial arm's sweep "
                     f"keeps the description's geometry (robot.mass_spread scales each link's inertia)")
    r = {k: v for k, v in cfg["robot"].items() if k not in ("scenario", "mass_spread")}
    _require(r.get("model") in SERIAL_MODELS, f"robot.model = {r.get('model')!r} is unknown; use planar2 or one of "
             f"{', '.join(SERIAL_MODELS)}")
    _require(0 <= cfg["robot"]["mass_spread"] < 1,
             f"robot.mass_spread = {cfg['robot']['mass_spread']} must be in [0, 1) (a relative half-width)")
    try:
        robot = serial_robot(r)
    except ScenarioError as err:
        raise SweepError(str(err)) from None
    try:
        leader = leader_from_config(cfg["leader"], robot.n_x, horizon=cfg["horizon"])
    except LeaderError as err:
        raise SweepError(f"{err} (a {robot.n_x}-D task)" if err.dimension else str(err)) from None
    ini = cfg["initial"]
    _require("q" in ini, f"initial.q is missing: the posture ({robot.n_q} joint angles) the agents start around")
    _require(len(ini["q"]) == robot.n_q and all(map(_is_num, ini["q"])),
             f"initial.q must be {robot.n_q} joint angles, got {ini['q']!r}")
    _require(ini["q_spread"] >= 0, f"initial.q_spread = {ini['q_spread']} must be ≥ 0 (a half-width in rad)")
    _require(ini["min_abs_det_j"] >= 0, f"initial.min_abs_det_j = {ini['min_abs_det_j']} must be ≥ 0")
    return robot, leader
