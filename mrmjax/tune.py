"""Differentiable gain tuning with optax (issues 4 and 14).

The rollout is differentiated in reverse mode (fixed-step RK4, checkpointed
within ``[integrator] memory_budget`` MiB, smoothed ``sgn``) with respect to
the log of every tuned gain, so gains stay positive; or, with ``[optimizer]
gradient = "central"``, the loss is differenced at ``± smoothing`` in each
log-gain (for a loss rippled finer than the optimiser's steps). Each optimiser step draws a fresh mini-batch of
scenarios around a base scenario, at a learning rate from ``[optimizer]
schedule``; a non-finite loss or gradient backs off the learning rate and
skips the update; the tuner state is checkpointed to disk after every step so
a run resumes. Every ``[validation] every`` steps the gains are run on a fixed
validation set (its own seed; by the training objective's forward rollout, or
by the evaluation's), and the tuner returns the best gains seen there (the
lowest ISE at a peak torque no higher than the starting gains'), not the last
step's.
Evaluation uses the exact ``sgn`` and the adaptive integrator on a held-out
set drawn from a third seed.

A sampled base scenario (``[implementation] control_period``, spec section 10)
is tuned as it runs: the digital controller's rollout (its plant sub-steps
replace ``[integrator]``), the effort term on the torque it holds, each member
of a mini-batch with its own draw of sensor noise and packet loss (a fixed key
per member and step: the noise enters by reparameterisation, the losses as
fixed draws), the held-out set with draws of its own seed.

    mrmjax tune TUNE.toml --out DIR [--resume]
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import functools
import json
import math
import os
import pathlib
import sys
import time
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import optax

import mrmjax
from mrmjax._budget import BudgetError
from mrmjax._config import INT, LIST, NUM, STR, check_keys, is_number, merge as _merge
from mrmjax import RK4, Gains, SamplingError, Scenario, ScenarioError, initial_state, is_symmetric, measure
from mrmjax.laws import LEMMA3_GAINS, driving_controllers
from mrmjax.quantity import settle_time

_N = NUM
SCHEMA = {
    "scenario": STR, "horizon": _N, "save_every": _N, "tune": LIST, "sign_eps": _N,
    "integrator": {"dt": _N, "schedule": LIST, "memory_budget": _N},
    "objective": {"ise": _N, "effort": _N, "terminal": _N, "itse": _N, "late_ise": _N, "late_start": _N,
                  "peak_torque": _N, "torque_excess": _N, "torque_limit": _N, "lemma3": _N},
    "distribution": {"q": _N, "qd": _N, "vhat": _N, "ahat_k": _N, "ahat_d": _N},
    "optimizer": {"steps": INT, "batch": INT, "learning_rate": _N, "clip": _N, "seed": INT,
                  "schedule": STR, "warmup": INT, "final_fraction": _N, "gradient": STR, "smoothing": _N},
    "validation": {"n": INT, "seed": INT, "every": INT, "program": STR, "horizon": _N},
    "evaluation": {"n": INT, "seed": INT, "horizon": _N},
}
DEFAULTS = {
    "horizon": 3.0, "save_every": 0.01, "sign_eps": 0.05,
    "integrator": {"dt": 1e-3, "schedule": [[1.0, 2.5e-5]], "memory_budget": 256.0},
    # late_ise: the ISE over [late_start, horizon] only (the steady state, after the transient)
    "objective": {"ise": 1.0, "effort": 0.0, "terminal": 0.0, "itse": 0.0, "late_ise": 0.0, "late_start": 0.0,
                  "peak_torque": 0.0, "torque_excess": 0.0, "torque_limit": 0.0, "lemma3": 0.0},
    "distribution": {"q": 0.1, "qd": 0.2, "vhat": 0.5, "ahat_k": 0.1, "ahat_d": 0.3},
    # gradient: "reverse" (reverse mode through the rollout) or "central" (central differences of the
    # training loss at ± smoothing in each log-gain: the mean derivative over that segment)
    "optimizer": {"steps": 20, "batch": 4, "learning_rate": 0.05, "clip": 1.0, "seed": 0,
                  "schedule": "constant", "warmup": 0, "final_fraction": 0.1, "gradient": "reverse", "smoothing": 0.05},
    # every = 0: no validation (the last step's gains); horizon: with program = "evaluation" only
    # (default: the training horizon)
    "validation": {"n": 8, "seed": 2016, "every": 1, "program": "training"},
    "evaluation": {"n": 16, "seed": 12345, "horizon": 20.0},
}
#: ``[optimizer] schedule``: the learning rate's shape over the steps (:func:`learning_rate_at`).
SCHEDULES = ("constant", "cosine", "exponential")
#: ``[optimizer] gradient``: reverse mode through the rollout (:func:`make_grad`), or central
#: differences of the training loss at ``± smoothing`` in each log-gain (:func:`make_central`).
GRADIENTS = ("reverse", "central")
#: ``[validation] program``: the training objective's forward rollout (smoothed ``sgn``,
#: fixed-step RK4, the training horizon), or the held-out evaluation's (exact ``sgn``,
#: adaptive integrator, ``[validation] horizon``: costlier, about 2× a gradient step here).
VALIDATION_PROGRAMS = ("training", "evaluation")


class TuneError(ValueError):
    """A tuning file that cannot be run as written."""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    base: Scenario
    source: str
    tune: tuple[str, ...]
    horizon: float
    save_every: float
    sign_eps: float
    integrator: RK4
    objective: dict
    distribution: dict
    optimizer: dict
    validation: dict
    evaluation: dict


def _check(cfg: dict, schema: dict, prefix: str = "") -> None:
    """Keys and kinds (shared with scenario files), then no negative number."""
    check_keys(cfg, schema, TuneError, prefix)
    for k, v in cfg.items():
        if isinstance(v, dict):
            _check(v, schema[k], prefix + k + ".")
        elif is_number(v) and v < 0:
            raise TuneError(f"{prefix + k!r} = {v} must be ≥ 0")


def load_config(source: str | pathlib.Path | dict, *, memory_budget=None) -> TuneConfig:
    """Read and validate a tuning file (eagerly, before anything compiles);
    :class:`TuneBudgetError` when :func:`memory_estimate` is above
    ``memory_budget`` (as :func:`mrmjax.load_scenario`'s)."""
    if isinstance(source, dict):
        raw, where = copy.deepcopy(source), "<dict>"
    else:
        where = str(source)
        try:
            raw = tomllib.loads(pathlib.Path(source).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise TuneError(f"{where}: {err}") from None
    check_keys(raw, SCHEMA, TuneError)
    budget = raw.get("integrator", {}).get("memory_budget")
    if budget is not None and budget <= 0:
        raise TuneError(f"integrator.memory_budget = {budget} must be > 0: the MiB the gradient's backward pass may "
                        f"use (default {DEFAULTS['integrator']['memory_budget']:g}; a small one, e.g. 1, gives the "
                        "least-memory checkpointing)")
    _check(raw, SCHEMA)
    if "scenario" not in raw:
        raise TuneError("'scenario' is missing: the base scenario (embedded name or path) to tune around")
    if "tune" not in raw or not raw["tune"]:
        raise TuneError("'tune' is missing or empty: list the gains to tune (the scenario's law's gain names)")
    cfg = _merge(DEFAULTS, raw)
    if not cfg["save_every"] > 0:
        raise TuneError(f"save_every = {cfg['save_every']} must be > 0 s (the interval of the saved samples the losses sum)")
    scen = cfg["scenario"]
    if not isinstance(source, dict) and scen not in mrmjax.BUILTIN and not os.path.isabs(scen):
        cand = pathlib.Path(source).parent / scen
        scen = str(cand) if cand.exists() else scen
    try:
        base = mrmjax.load_scenario(scen, overrides={"observer": {"sign_eps": float(cfg["sign_eps"])}},
                                    memory_budget=math.inf)  # its own horizon is not run: memory_estimate below
    except ScenarioError as err:
        raise TuneError(f"scenario: {err}") from None
    law = base.params.law
    if not law.drives:
        raise TuneError(f"scenario: tuning needs a controller, a law that commands a torque "
                        f"({', '.join(driving_controllers())}, or a law of your own), not {law.name} alone")
    unknown = [g for g in raw["tune"] if g not in law.gain_names]
    if unknown:
        raise TuneError(f"tune: {unknown[0]!r} is not a gain of {law.name}; choose from {', '.join(law.gain_names)}")
    smp = base.params.sampling
    if smp is not None:  # the sample grid of the training and evaluation horizons, before anything compiles
        for key, horizon in (("horizon", cfg["horizon"]), ("evaluation.horizon", cfg["evaluation"]["horizon"])):
            try:
                mrmjax.sample_grid(float(horizon), float(cfg["save_every"]), smp.period, smp.substeps)
            except SamplingError as err:
                raise TuneError(f"{key} = {horizon} with the scenario's implementation.control_period = "
                                f"{smp.period}: {err}") from None
    if cfg["sign_eps"] <= 0:
        raise TuneError("sign_eps must be > 0: the exact sgn has no useful gradient")
    graph = base.params.graph
    if cfg["objective"]["lemma3"] > 0 and not set(LEMMA3_GAINS) <= set(law.gain_names):
        raise TuneError(f"objective.lemma3 penalises Lemma 3's conditions on the observer (8)'s k1, k2, k3, which "
                        f"{law.name} does not have: set objective.lemma3 = 0")
    if cfg["objective"]["lemma3"] > 0 and (hasattr(graph, "times") or not is_symmetric(graph.adjacency)):
        raise TuneError("objective.lemma3 penalises Lemma 3's k1 < 4 k2 λmin(H), which holds for one fixed undirected "
                        "graph only; the scenario's graph is " + ("switching" if hasattr(graph, "times") else "directed")
                        + ": set objective.lemma3 = 0")
    for k in ("steps", "batch"):
        if cfg["optimizer"][k] < 1:
            raise TuneError(f"optimizer.{k} must be ≥ 1")
    if cfg["objective"]["torque_excess"] > 0 and cfg["objective"]["torque_limit"] <= 0:
        raise TuneError("objective.torque_excess needs objective.torque_limit > 0 (N·m): the peak |τ| it penalises above")
    _check_late_window(cfg)
    if cfg["evaluation"]["n"] < 1:
        raise TuneError("evaluation.n must be ≥ 1")
    _check_schedule(cfg["optimizer"])
    val = cfg["validation"]
    if val["program"] not in VALIDATION_PROGRAMS:
        raise TuneError(f"validation.program = {val['program']!r}: choose from {', '.join(VALIDATION_PROGRAMS)}")
    if val["program"] == "training" and "horizon" in val:
        raise TuneError("validation.horizon is for program = \"evaluation\" only: the \"training\" program "
                        "validates over the training horizon")
    if val["program"] == "evaluation":
        val.setdefault("horizon", cfg["horizon"])
    if val["n"] < 1:
        raise TuneError("validation.n must be ≥ 1 (validation.every = 0 turns validation off)")
    if val.get("horizon", 1) <= 0:
        raise TuneError(f"validation.horizon = {val['horizon']} must be > 0 s (default: the training horizon)")
    if val["seed"] == cfg["evaluation"]["seed"]:
        raise TuneError(f"validation.seed = evaluation.seed = {val['seed']}: the validation set, which picks the "
                        "gains, must not be the held-out set that judges them; give another seed")
    _check_save_grid(cfg)
    _check_steps(cfg["integrator"])
    sched = tuple((float(t), float(h)) for t, h in cfg["integrator"]["schedule"])
    integ = RK4(dt=float(cfg["integrator"]["dt"]), schedule=sched, checkpoint=True,
                memory_budget=float(cfg["integrator"]["memory_budget"]))
    out = TuneConfig(base=base, source=str(scen), tune=tuple(raw["tune"]), horizon=float(cfg["horizon"]),
                     save_every=float(cfg["save_every"]),
                     sign_eps=float(cfg["sign_eps"]), integrator=integ, objective=cfg["objective"],
                     distribution=cfg["distribution"], optimizer=cfg["optimizer"], validation=val,
                     evaluation=cfg["evaluation"])
    from mrmjax import _budget

    _budget.check(memory_estimate(out), _budget.memory_budget(memory_budget), TuneBudgetError)
    return out


class TuneBudgetError(TuneError, BudgetError):
    """A tuning run whose estimated memory (:func:`memory_estimate`) is above the budget."""


#: A reverse-mode RK4 step's residuals over its input state (measured from
#: :func:`mrmjax.checkpoint_schedule`: 21× for sim2's (29), 34× for (43)).
RESIDUAL_FACTOR = 40


def memory_estimate(cfg: TuneConfig):
    """The :class:`~mrmjax._budget.Estimate` of a tuning run (shapes only):
    a training batch's saved records (2 numbers a save, kept with their
    cotangents: × 3 in reverse mode), its backward pass (the checkpoint plan
    that ``[integrator] memory_budget`` picks, :func:`mrmjax.checkpoint_plan`, with
    a step's residuals :data:`RESIDUAL_FACTOR` × its state; a sampled
    controller's scan keeps every sample's), the validation and evaluation
    batches' records and states."""
    from mrmjax import _budget as B

    p = cfg.base.params
    rob, n, item = p.robot, p.n_agents, jnp.dtype(p.a_k.dtype).itemsize
    state = B.state_numbers(n, rob.n_x, rob.n_q, rob.n_d, rob.n_k) * item
    batch, reverse = int(cfg.optimizer["batch"]), cfg.optimizer["gradient"] == "reverse"
    saves = lambda h: round(float(h) / cfg.save_every) + 1
    rec = 2 * item
    per_save = batch * rec * (3 if reverse else 1)
    parts = [(f"training records {batch} × {saves(cfg.horizon):.4g} saves", float(saves(cfg.horizon)) * per_save, "")]
    smp = p.sampling
    if reverse and smp is None:
        segs = [(m, k) for m, k, _ in mrmjax.rk4_segments(cfg.integrator, cfg.horizon, cfg.save_every)]
        s_b, r_b = batch * state, batch * state * RESIDUAL_FACTOR
        plans = mrmjax.checkpoint_plan(segs, s_b, r_b, cfg.integrator.memory_budget * 2**20)
        parts.append(("backward pass (checkpointed)", float(mrmjax.checkpoint_peak_bytes(segs, plans, s_b, r_b)),
                      "shorten the horizon, a smaller optimizer.batch, or a larger integrator.dt"))
    elif reverse:
        samples = round(cfg.horizon / smp.period)
        ring = B.ring_numbers(smp.buffer, n, rob.n_x, p.controller) * item
        parts.append((f"backward pass ({samples:.3g} samples kept)",
                      float(samples) * batch * (state * RESIDUAL_FACTOR + ring),
                      "shorten the horizon, a smaller optimizer.batch, a shorter implementation.delay, or "
                      "optimizer.gradient = \"central\""))
    for key, count, horizon in (("validation", cfg.validation["n"], cfg.validation.get("horizon", cfg.horizon)),
                                ("evaluation", cfg.evaluation["n"], cfg.evaluation["horizon"])):
        parts.append((f"{key} records {count} × {saves(horizon):.4g} saves",
                      float(count) * (saves(horizon) * rec * B.OUTPUT_COPIES + state * B.CARRY_COPIES),
                      f"fewer {key}.n or a shorter {key}.horizon"))
    parts[0] = (parts[0][0], parts[0][1], B.save_fix(cfg.horizon, cfg.save_every, per_save,
                                                     sum(q[1] for q in parts[1:]), None) + ", or a smaller optimizer.batch")
    return B.Estimate(f"tuning (batch {batch}, horizon {cfg.horizon:g} s, save_every {cfg.save_every:g} s)", tuple(parts))


def _check_steps(it: dict) -> None:
    """``[integrator]``: ``dt`` > 0 and ``schedule`` pairs ``[t_end, dt]`` of
    positive numbers in increasing ``t_end``."""
    if not it["dt"] > 0:
        raise TuneError(f"integrator.dt = {it['dt']} must be > 0 s (the RK4 step)")
    sched = it["schedule"]
    pairs = [p for p in sched if isinstance(p, list) and len(p) == 2 and all(map(is_number, p))]
    if len(pairs) != len(sched) or not all(t > 0 and h > 0 for t, h in pairs):
        raise TuneError(f"integrator.schedule must be [[t_end, dt], ...] with t_end, dt > 0 s, got {sched!r}")
    if any(b[0] <= a[0] for a, b in zip(pairs, pairs[1:])):
        raise TuneError(f"integrator.schedule must be in strictly increasing t_end, got {sched!r}")


def _check_save_grid(cfg: dict) -> None:
    """Every horizon (training, evaluation, validation) a whole multiple of
    ``save_every``: the losses are trapezoids over the saved samples."""
    save = cfg["save_every"]
    for key, horizon in (("horizon", cfg["horizon"]), ("evaluation.horizon", cfg["evaluation"]["horizon"]),
                         ("validation.horizon", cfg["validation"].get("horizon", cfg["horizon"]))):
        n = round(horizon / save)
        if n < 1 or abs(n * save - horizon) > 1e-9 * horizon:
            raise TuneError(f"{key} = {horizon} must be a positive whole multiple of save_every = {save}")


def _check_late_window(cfg: dict) -> None:
    """``late_ise`` needs a window ``[late_start, horizon]`` of at least one save
    interval that starts on the save grid (the term is the trapezoid over the saved
    samples from ``late_start`` on, no interpolation)."""
    w, horizon, save = cfg["objective"], float(cfg["horizon"]), float(cfg["save_every"])
    if w["late_ise"] > 0 and not 0 < w["late_start"] <= horizon - save:
        raise TuneError(f"objective.late_ise needs 0 < objective.late_start ≤ horizon − save_every = {horizon - save:g} s "
                        f"(late_start = {w['late_start']:g}): the start of the late window, in which the ISE is taken")
    if w["late_ise"] > 0 and abs(w["late_start"] / save - round(w["late_start"] / save)) > 1e-9:
        raise TuneError(f"objective.late_start = {w['late_start']:g} s must be a multiple of save_every = {save:g} s: "
                        "the late window starts on a saved sample")
    if w["late_ise"] == 0 and w["late_start"] > 0:
        raise TuneError("objective.late_start is set but objective.late_ise = 0: give the late window's weight too")


def _check_schedule(o: dict) -> None:
    if o["schedule"] not in SCHEDULES:
        raise TuneError(f"optimizer.schedule = {o['schedule']!r} is not a schedule; choose from {', '.join(SCHEDULES)}")
    if o["warmup"] >= o["steps"]:
        raise TuneError(f"optimizer.warmup = {o['warmup']} must be < optimizer.steps = {o['steps']}: the steps over "
                        "which the rate ramps up to learning_rate")
    if o["learning_rate"] <= 0:
        raise TuneError("optimizer.learning_rate must be > 0")
    if o["gradient"] not in GRADIENTS:
        raise TuneError(f"optimizer.gradient = {o['gradient']!r}: choose from {', '.join(GRADIENTS)} (\"central\": "
                        "central differences at ± optimizer.smoothing in each log-gain)")
    if not 0 < o["smoothing"] <= 1:
        raise TuneError(f"optimizer.smoothing = {o['smoothing']} must be in (0, 1]: the half-width, in log-gain, of "
                        "the central differences of optimizer.gradient = \"central\" (0.05: ± 5 %)")
    if not 0 < o["final_fraction"] <= 1:
        raise TuneError(f"optimizer.final_fraction = {o['final_fraction']} must be in (0, 1]: the last step's rate "
                        "as a fraction of learning_rate (cosine and exponential schedules)")


def config_dict(cfg: TuneConfig) -> dict:
    """The tuning configuration as the file's keys, defaults filled in (for ``index.html``)."""
    return {"scenario": cfg.source, "tune": list(cfg.tune), "horizon": cfg.horizon, "save_every": cfg.save_every,
            "sign_eps": cfg.sign_eps, "integrator": {"dt": cfg.integrator.dt, "schedule": cfg.integrator.schedule,
                                                     "memory_budget": cfg.integrator.memory_budget},
            "objective": cfg.objective, "distribution": cfg.distribution, "optimizer": cfg.optimizer,
            "validation": cfg.validation, "evaluation": cfg.evaluation}


# -- scenarios around the base ---------------------------------------------------------
def draw_states(cfg: TuneConfig, params, key: jax.Array, n: int):
    """``n`` initial states around the base scenario's: uniform perturbations of
    ``q``, ``q̇``, ``v̂`` (absolute) and ``â_k``, ``â_d`` (relative), sizes from
    ``[distribution]``."""
    s0, d = cfg.base.state0, cfg.distribution

    def one(k):
        ks = jax.random.split(k, 5)
        u = lambda kk, x, w: jax.random.uniform(kk, x.shape, x.dtype, -w, w)
        q = s0.q + u(ks[0], s0.q, d["q"])
        qd = s0.qd + u(ks[1], s0.qd, d["qd"])
        vhat = s0.vhat + u(ks[2], s0.vhat, d["vhat"]) if "vhat" in s0.fields else None  # a law estimating Ẋ0
        ak = s0.ahat_k * (1 + u(ks[3], s0.ahat_k, d["ahat_k"]))
        ad = s0.ahat_d * (1 + u(ks[4], s0.ahat_d, d["ahat_d"]))
        return initial_state(params, q, qd, vhat, ak, ad)

    return jax.vmap(one)(jax.random.split(key, n))


def draw_keys(cfg: TuneConfig, key: jax.Array, n: int) -> jax.Array | None:
    """``(n, 2)``: one sampled-controller key per member drawn with ``key``
    (sensor noise and packet losses differ between members, :class:`mrmjax.Sampling`);
    None for a continuous base scenario."""
    if cfg.base.params.sampling is None:
        return None
    return jax.random.split(jax.random.fold_in(key, 1), n)


def _rollouts(params, states, keys, horizon: float, save, **kw):
    """The batch's rollouts: :func:`mrmjax.rollout_batch`, or with ``keys``
    (a sampled controller) each member under its own key."""
    if keys is None:
        return mrmjax.rollout_batch(params, states, horizon, save=save, **kw)
    one = lambda s, k: mrmjax.rollout(params.replace(sampling=params.sampling.replace(key=k)), s, horizon,
                                      save=save, **kw)
    return jax.vmap(one)(states, keys)


# -- objective ---------------------------------------------------------------------------
def _save(params, state, t, tau=None):
    """Squared tracking error and torque; ``tau``: the torque a sampled
    controller holds (it passes it), else the continuous field's at ``state``."""
    x, _ = measure(params, state)
    x0 = params.leader.derivatives(t, 0)[0]
    e2 = jnp.mean(jnp.sum((x - x0) ** 2, -1))
    if tau is None:
        tau = mrmjax.evaluate(params, state, t)[1].tau
    return {"e2": e2, "tau2": jnp.mean(jnp.sum(tau**2, -1))}


def gains_from(theta: dict, fixed: Gains) -> Gains:
    return fixed.replace(**{k: jnp.exp(v) for k, v in theta.items()})


def lemma3_violation(gains: Gains, lam_min, c12) -> jax.Array:
    """Squared violations of Lemma 3's sufficient conditions (0 when they hold):
    ``k3 > c1 + c2`` and ``k1 < 4 k2 λmin(H)``."""
    return jax.nn.relu(c12 - gains.k3) ** 2 + jax.nn.relu(gains.k1 - 4 * gains.k2 * lam_min) ** 2


def observer_bound_sum(leader, k1, horizon: float, n_grid: int = 2001) -> jax.Array:
    """``c1 + c2`` of Eq. (16) as a differentiable function of ``k1`` (they grow
    with it): sup over a grid of ``‖X0⃛ + (k1+1) Ẍ0‖`` and ``‖X0⁗ + (k1+1) X0⃛‖``."""
    ts = jnp.linspace(0.0, horizon, n_grid)
    d = jax.vmap(lambda t: leader.derivatives(t, 4))(ts)
    c1 = jnp.max(jnp.linalg.norm(d[:, 3] + (k1 + 1) * d[:, 2], axis=-1))
    c2 = jnp.max(jnp.linalg.norm(d[:, 4] + (k1 + 1) * d[:, 3], axis=-1))
    return c1 + c2


def late_window_ise(e2, save_every: float, late_start: float) -> jax.Array:
    """The ``late_ise`` term per scenario: the trapezoid of the squared error
    ``e2`` (``(batch, samples)``, saved every ``save_every`` s from 0) over
    ``[late_start, end]``; ``late_start`` lies on the save grid (:func:`load_config`)."""
    return trapezoid(e2[:, int(round(late_start / save_every)):], save_every)


def trapezoid(y, dt: float) -> jax.Array:
    """``∫ y dt`` per row of ``y`` ``(batch, samples)`` sampled every ``dt``: the trapezoid rule."""
    return jnp.sum((y[:, 1:] + y[:, :-1]) * 0.5, -1) * dt


def make_loss(cfg: TuneConfig, horizon: float, integrator, save_every: float = 0.01):
    """``loss(theta, states, keys=None) -> (loss, terms)`` over a batch of
    initial states (``keys``: :func:`draw_keys`, for a sampled controller)."""
    params, w = cfg.base.params, cfg.objective
    observed = set(LEMMA3_GAINS) <= set(params.law.gain_names)
    lam = float(mrmjax.lambda_min_h(params.graph)) if observed else 0.0

    def loss(theta, states, keys=None):
        gains = gains_from(theta, params.gains)
        p = params.replace(gains=gains)
        sols = _rollouts(p, states, keys, horizon, _save, save_every=save_every, integrator=integrator)
        ts = sols.ts[0]
        peak = jnp.max(sols.health.peak_torque, -1)
        trap = lambda y: trapezoid(y, save_every)
        terms = {
            "ise": trap(sols.ys["e2"]),
            "effort": trap(sols.ys["tau2"]),
            "terminal": sols.ys["e2"][:, -1],
            "itse": trap(sols.ys["e2"] * ts),
            "late_ise": late_window_ise(sols.ys["e2"], save_every, w["late_start"]),
            "peak_torque": peak,
        }
        if w["torque_limit"] > 0:
            terms["torque_excess"] = jax.nn.relu(peak / w["torque_limit"] - 1.0) ** 2
        terms = {k: jnp.mean(v) for k, v in terms.items()}
        if observed:  # Lemma 3's conditions, on the observer (8)'s gains (load_config: lemma3 > 0 needs them)
            terms["lemma3"] = lemma3_violation(gains, lam, observer_bound_sum(params.leader, gains.k1, horizon))
        total = sum(w[k] * terms[k] for k in terms if w[k] > 0)
        return total, {**terms, "peak_torque_max": jnp.max(peak)}  # the batch's largest peak: reported, not weighted

    return loss


# -- the tuner -----------------------------------------------------------------------------
def learning_rate_at(optimizer: dict, step: int) -> float:
    """The learning rate of step ``step`` (0-based) of ``[optimizer]``, before
    any back-off: a linear ramp ``lr (step + 1) / (warmup + 1)`` over the
    first ``warmup`` steps, then ``lr`` (``constant``), a half cosine from
    ``lr`` to ``final_fraction lr`` at the last step (``cosine``), or a
    geometric decay between the same two rates (``exponential``)."""
    lr, warmup, n = float(optimizer["learning_rate"]), int(optimizer["warmup"]), int(optimizer["steps"])
    if step < warmup:
        return lr * (step + 1) / (warmup + 1)
    if optimizer["schedule"] == "constant" or n - 1 == warmup:
        return lr
    u, f = (step - warmup) / (n - 1 - warmup), float(optimizer["final_fraction"])
    if optimizer["schedule"] == "cosine":
        return lr * (f + (1 - f) * 0.5 * (1 + math.cos(math.pi * u)))
    return lr * f**u


def best_validation(entries: list[dict]) -> dict:
    """The validation entry whose gains the tuner returns: among those with
    every validation run finite and a peak torque no higher than the first
    entry's (the starting gains'), the lowest ISE mean, the earliest on a tie;
    the first entry when none qualifies."""
    limit = entries[0]["peak_torque_max"]
    ok = [e for e in entries if e["nonfinite_fraction"] == 0 and e["ise_mean"] is not None
          and limit is not None and e["peak_torque_max"] <= limit]
    return min(ok, key=lambda e: e["ise_mean"]) if ok else entries[0]


def _optimizer(cfg: TuneConfig):
    o = cfg.optimizer
    return optax.chain(optax.clip_by_global_norm(o["clip"]),
                       optax.inject_hyperparams(optax.adam)(learning_rate=o["learning_rate"]))


def _save_ckpt(path: pathlib.Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


#: The training programs built so far (:func:`_kept`), newest last, at most
#: ``_KEPT_PROGRAMS`` of them.
_PROGRAMS: collections.OrderedDict = collections.OrderedDict()
_KEPT_PROGRAMS = 8


def _program_key(kind: str, cfg: TuneConfig):
    """What the training loss is built from (:func:`make_loss`): the base
    ``Params`` (structure and every leaf's bytes), the objective, horizon,
    integrator and save interval; None where some part cannot be hashed."""
    leaves, tree = jax.tree.flatten(cfg.base.params)
    arrays = [np.asarray(x) for x in leaves]
    try:
        key = (kind, tree, tuple((a.dtype.str, a.shape, a.tobytes()) for a in arrays),
               tuple(sorted(cfg.objective.items())), float(cfg.horizon), cfg.integrator, float(cfg.save_every))
        hash(key)
    except (TypeError, ValueError):
        return None
    return key


def _kept(kind: str, cfg: TuneConfig, build):
    """``build()``'s jitted program, or the one already built from an equal
    configuration (:func:`_program_key`): JAX caches traces by function, so
    the same function is neither traced nor compiled again (a validation, a
    resumed run, or a second ``tune`` in one process)."""
    key = _program_key(kind, cfg)
    try:
        if key is not None and key in _PROGRAMS:
            _PROGRAMS.move_to_end(key)
            return _PROGRAMS[key]
    except (TypeError, ValueError):  # a structure whose static parts do not compare
        return build()
    fn = build()
    if key is not None:
        _PROGRAMS[key] = fn
        while len(_PROGRAMS) > _KEPT_PROGRAMS:
            _PROGRAMS.popitem(last=False)
    return fn


def make_grad(cfg: TuneConfig):
    """The jitted ``value_and_grad`` of the training loss (one compilation per
    configuration; an equal configuration gets the same function back, so
    it is traced and compiled once: :func:`_kept`)."""
    loss = lambda: make_loss(cfg, cfg.horizon, cfg.integrator, cfg.save_every)
    return _kept("grad", cfg, lambda: jax.jit(jax.value_and_grad(loss(), has_aux=True)))


def make_forward(cfg: TuneConfig):
    """The jitted training loss, ``(theta, states[, keys]) -> (loss, terms)``,
    forward only (kept as :func:`make_grad`'s)."""
    return _kept("forward", cfg, lambda: jax.jit(make_loss(cfg, cfg.horizon, cfg.integrator, cfg.save_every)))


def central_differences(f, theta: dict, sigma: float):
    """``((loss, terms), grads)`` of ``f(theta) -> (loss, terms)``: each
    ``grads[k]`` is ``(L(θ + σ e_k) − L(θ − σ e_k)) / 2σ``, the mean of ∂L/∂θ_k
    over ``[θ_k − σ, θ_k + σ]``. Where one side's loss is not finite (a probe
    outside the integrator's stable range, the step itself inside it), the
    one-sided difference from the finite side and ``L(θ)``; where both are
    not, NaN (the tuner then skips the step)."""
    value, terms = f(theta)
    v = float(value)
    grads = {}
    for k in theta:
        up, down = (float(f({**theta, k: theta[k] + s})[0]) for s in (sigma, -sigma))
        if np.isfinite(up) and np.isfinite(down):
            g = (up - down) / (2 * sigma)
        elif np.isfinite(up):
            g = (up - v) / sigma
        elif np.isfinite(down):
            g = (v - down) / sigma
        else:
            g = float("nan")
        grads[k] = jnp.asarray(g, jnp.result_type(theta[k]))
    return (value, terms), grads


def make_central(cfg: TuneConfig):
    """``(theta, states[, keys]) -> ((loss, terms), grads)`` as :func:`make_grad`'s,
    but with :func:`central_differences` of the training loss at ``σ =
    [optimizer] smoothing`` in log-gain, on the same scenarios (and the same
    sampled-controller keys) for every probe: ``2 len(tune) + 1`` calls of
    :func:`make_forward`'s program, no reverse pass.

    For a loss rippled at a finer scale than the optimiser's steps, where the
    exact derivative says nothing of the trend (controller (43) over 10 s:
    docs/tuning.md, "A rippled loss")."""
    forward, sigma = make_forward(cfg), float(cfg.optimizer["smoothing"])

    def central(theta, states, keys=None):
        f = (lambda th: forward(th, states)) if keys is None else (lambda th: forward(th, states, keys))
        return central_differences(f, theta, sigma)

    return central


def make_validate(cfg: TuneConfig):
    """``validate(theta) -> dict`` (``ise_mean``, ``peak_torque_max``,
    ``nonfinite_fraction``, and more) of the gains ``theta`` on the fixed
    validation set, ``[validation] n`` scenarios drawn from its own seed.
    ``program = "training"``: the training objective's forward
    (:func:`make_forward`: its ``ise`` term, the batch's largest peak torque,
    the loss; a non-finite loss counts as all runs non-finite);
    ``"evaluation"``: :func:`evaluate_gains` (exact ``sgn``, adaptive
    integrator) over ``[validation] horizon``, with the evaluation's ``n`` and
    horizon the held-out evaluation's compiled program."""
    v = cfg.validation
    k_val = jax.random.PRNGKey(v["seed"])
    states, keys = draw_states(cfg, cfg.base.params, k_val, v["n"]), draw_keys(cfg, k_val, v["n"])
    if v["program"] == "evaluation":
        keep = ("ise_mean", "ise_max", "peak_torque_max", "nonfinite_fraction", "settled_fraction")

        def validate(theta):
            r = evaluate_gains(cfg, gains_from(theta, cfg.base.params.gains), states, float(v["horizon"]), keys)
            return {k: r[k] for k in keep}

        return validate
    forward = make_forward(cfg)

    def validate(theta):
        loss, terms = forward(theta, states) if keys is None else forward(theta, states, keys)
        ok = bool(np.isfinite(float(loss)))
        return {"ise_mean": float(terms["ise"]) if ok else None, "peak_torque_max": float(terms["peak_torque_max"]),
                "nonfinite_fraction": 0.0 if ok else 1.0, "loss": float(loss)}

    return validate


def tune(cfg: TuneConfig, out: pathlib.Path, *, resume: bool = False, log=print, grad_fn=None,
         validate_fn=None) -> dict:
    """Run the optimiser; returns ``{"theta", "history", "validation", "best",
    "last_theta"}``: ``theta`` is the best on validation (:func:`best_validation`;
    the last step's when ``[validation] every = 0``), ``validation`` one entry
    per validation (after 0 steps, every ``every`` steps, and after the last).
    Checkpoints to ``out/tuner_state.npz`` after every step; ``resume``
    continues from it. ``grad_fn`` and ``validate_fn`` (``theta -> dict`` with
    ``ise_mean``, ``peak_torque_max``, ``nonfinite_fraction``) default to
    :func:`make_grad` (:func:`make_central` for ``[optimizer] gradient =
    "central"``) and :func:`make_validate` of ``cfg``."""
    out.mkdir(parents=True, exist_ok=True)
    if grad_fn is None:
        grad_fn = make_grad(cfg) if cfg.optimizer["gradient"] == "reverse" else make_central(cfg)
    every = int(cfg.validation["every"])
    if every and validate_fn is None:
        validate_fn = make_validate(cfg)
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    opt = _optimizer(cfg)
    opt_state = opt.init(theta)
    history, validation, start = [], [], 0
    ckpt = out / "tuner_state.npz"
    leaves, tdef = jax.tree.flatten(opt_state)
    if resume and ckpt.exists():
        z = np.load(ckpt)
        theta = {k: jnp.asarray(z[f"theta_{k}"]) for k in cfg.tune}
        opt_state = jax.tree.unflatten(tdef, [jnp.asarray(z[f"opt_{i}"]) for i in range(len(leaves))])
        history = json.loads(str(z["history"]))
        validation = json.loads(str(z["validation"])) if "validation" in z else []
        start = int(z["step"])
        log(f"resumed at step {start}")

    def validate(after: int) -> None:
        t = time.perf_counter()
        r = validate_fn(theta)
        validation.append({"after_steps": after, **r, "gains": {k: float(jnp.exp(v)) for k, v in theta.items()},
                           "theta": {k: float(v) for k, v in theta.items()}})
        best = best_validation(validation)["after_steps"]
        log(f"validation after {after} steps: ISE {r['ise_mean']}, peak torque {r['peak_torque_max']}"
            f" (best: after {best} steps; {time.perf_counter() - t:.0f}s)")

    if every and not validation:
        validate(0)  # the starting gains: the baseline every later entry must beat
    key = jax.random.PRNGKey(cfg.optimizer["seed"])
    n_steps, batch = cfg.optimizer["steps"], cfg.optimizer["batch"]
    n_bad = sum(not h["finite"] for h in history)
    t0 = time.perf_counter()
    for step in range(start, n_steps):
        k_step = jax.random.fold_in(key, step)
        states, keys = draw_states(cfg, cfg.base.params, k_step, batch), draw_keys(cfg, k_step, batch)
        (value, terms), grads = grad_fn(theta, states) if keys is None else grad_fn(theta, states, keys)
        finite = bool(np.isfinite(float(value))) and all(bool(np.isfinite(float(g))) for g in grads.values())
        n_bad += not finite  # back off: halve the rate for this and every later step, keep the gains
        lr = learning_rate_at(cfg.optimizer, step) * 0.5**n_bad
        hp = opt_state[1].hyperparams
        hp["learning_rate"] = jnp.asarray(lr, dtype=jnp.asarray(hp["learning_rate"]).dtype)
        if finite:
            updates, opt_state = opt.update(grads, opt_state, theta)
            theta = optax.apply_updates(theta, updates)
        rec = {"step": step, "loss": float(value), "finite": finite,
               "gains": {k: float(jnp.exp(v)) for k, v in theta.items()},
               "terms": {k: float(v) for k, v in terms.items()}, "learning_rate": lr}
        history.append(rec)
        if every and ((step + 1) % every == 0 or step + 1 == n_steps):
            validate(step + 1)
        leaves = jax.tree.leaves(opt_state)
        _save_ckpt(ckpt, {**{f"theta_{k}": np.asarray(v) for k, v in theta.items()},
                          **{f"opt_{i}": np.asarray(l) for i, l in enumerate(leaves)},
                          "history": json.dumps(history), "validation": json.dumps(validation), "step": step + 1})
        el = time.perf_counter() - t0
        done = step + 1 - start
        eta = el / done * (n_steps - step - 1)
        gains_s = " ".join(f"{k}={v:.4g}" for k, v in rec["gains"].items())
        log(f"[{step + 1}/{n_steps}] loss {value:.5g} {'' if finite else '(non-finite: backed off) '}"
            f"lr {lr:.3g} {gains_s}  {el:.0f}s elapsed, ~{eta:.0f}s left")
    if not validation:
        return {"theta": theta, "last_theta": theta, "history": history, "validation": [], "best": None}
    best = best_validation(validation)
    best_theta = {k: jnp.asarray(v) for k, v in best["theta"].items()}
    return {"theta": best_theta, "last_theta": theta, "history": history, "validation": validation, "best": best}


# -- evaluation ------------------------------------------------------------------------------
def evaluate_gains(cfg: TuneConfig, gains: Gains, states, horizon: float, keys=None) -> dict:
    """Held-out figures with the exact ``sgn`` and the adaptive integrator
    (a sampled controller: its own rollout, member ``i`` under ``keys[i]``)."""
    params = cfg.base.params.replace(gains=gains, sign_eps=0.0)
    sols = _evaluation_program(horizon, keys is not None)(params, states, keys)
    ts = np.asarray(sols.ts[0])
    e = np.asarray(sols.ys["emax"])
    e2 = np.asarray(sols.ys["e2"])
    ise = np.sum((e2[:, 1:] + e2[:, :-1]) * 0.5, -1) * (ts[1] - ts[0])
    bad = np.asarray(sols.health.nonfinite) | ~np.isfinite(ise)
    ok = ~bad
    settle = []
    for i in np.nonzero(ok)[0]:
        st = settle_time(ts, e[i], 1e-2)
        settle.append(np.inf if st is None else st)
    peak = np.max(np.asarray(sols.health.peak_torque), -1)
    med = float(np.median(settle)) if settle else None
    return {
        "ise_mean": float(np.mean(ise[ok])) if ok.any() else None,
        "ise_max": float(np.max(ise[ok])) if ok.any() else None,
        "settle_time_median": med if med is None or np.isfinite(med) else None,
        "settled_fraction": float(np.mean(np.isfinite(settle))) if settle else 0.0,
        "peak_torque_max": float(np.max(peak[ok])) if ok.any() else None,
        "nonfinite_fraction": float(np.mean(bad)),
        "n": int(len(ise)),
        "per_scenario_ise": [float(x) for x in ise],
        "_trace": (ts, e),
    }


@functools.lru_cache(maxsize=None)
def _evaluation_program(horizon: float, keyed: bool = False):
    """The jitted held-out rollout ``(params, states, keys)``: one compilation
    serves the paper's and the tuned gains (they are array leaves of ``params``)."""
    if keyed:
        return jax.jit(lambda p, s, k: _rollouts(p, s, k, horizon, _save_eval))
    run = lambda p, s: mrmjax.rollout(p, s, horizon, integrator=mrmjax.Adaptive(), save=_save_eval)
    batch = jax.jit(jax.vmap(run, in_axes=(None, 0)))
    return lambda p, s, k: batch(p, s)


def _save_eval(params, state, t):
    x, _ = measure(params, state)
    x0 = params.leader.derivatives(t, 0)[0]
    d2 = jnp.sum((x - x0) ** 2, -1)
    return {"e2": jnp.mean(d2), "emax": jnp.sqrt(jnp.max(d2))}


def _fragment(cfg: TuneConfig, gains: dict, out: pathlib.Path) -> str:
    """``tuned.toml``: ``extends`` the base scenario (an embedded name, or its
    file relative to ``out``, where ``extends`` is resolved), then ``[gains]``."""
    parent = cfg.source
    if parent not in mrmjax.BUILTIN:
        parent = pathlib.Path(os.path.relpath(pathlib.Path(parent).resolve(), pathlib.Path(out).resolve())).as_posix()
    lines = [f"# Gains tuned by `mrmjax tune` around {cfg.source}.", f'extends = "{parent}"',
             f'name = "{pathlib.Path(cfg.source).stem}_tuned"', "", "[gains]"]
    lines += [f"{k} = {v!r}" for k, v in gains.items()]
    return "\n".join(lines) + "\n"


def _base_label(cfg: TuneConfig) -> str:
    """What the evaluation's ``paper`` entry holds: the gains of the base
    scenario, which are the paper's for its own scenarios only (a tuning run
    may start from another file, e.g. an earlier run's ``tuned.toml``)."""
    if cfg.source in mrmjax.BUILTIN:  # the paper's four
        return "paper gains"
    return f"base gains ({cfg.source})"


def _plots(out: pathlib.Path, history: list, paper: dict, tuned: dict, validation: list = (),
           base_label: str = "paper gains") -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy([h["step"] + 1 for h in history], [h["loss"] for h in history], "o-", label="training loss (mini-batch)")
    val = [v for v in validation if v["ise_mean"] is not None]
    if val:
        best = best_validation(list(validation))
        ax.semilogy([v["after_steps"] for v in val], [v["ise_mean"] for v in val], "s-", label="validation ISE")
        ax.semilogy([best["after_steps"]], [best["ise_mean"]], "k*", ms=12, label="kept (best on validation)")
    ax.legend(fontsize=8)
    ax.set(xlabel="steps taken", ylabel="loss / ISE", title="tuning: training loss, validation ISE")
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, r in ((base_label, paper), ("tuned gains", tuned)):
        ts, e = r["_trace"]
        ax.semilogy(ts, np.nanmedian(e, 0), label=f"{label} (median)")
        ax.fill_between(ts, np.nanmin(e, 0), np.nanmax(e, 0), alpha=0.2)
    ax.axhline(1e-2, color="k", lw=0.5)
    ax.set(xlabel="t [s]", ylabel="max_i ‖X_i − X0‖ [m]", title="held-out scenarios: before / after")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "before_after.png", dpi=110)
    plt.close(fig)
    return ["loss.png", "before_after.png"]


def tune_main(argv: list[str], *, debug: bool = False) -> int:
    """``mrmjax tune TUNE.toml --out DIR [--resume] [--memory-budget SIZE]``;
    its exit status, a failure reported as one line (:mod:`mrmjax._exit`)."""
    from mrmjax._exit import run as run_command

    return run_command("tune", lambda: _tune_main(argv), debug=debug, errors=(TuneError,))


def _tune_main(argv: list[str]) -> int:
    from mrmjax._exit import ArgumentParser

    ap = ArgumentParser(prog="mrmjax tune")
    ap.add_argument("config")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--memory-budget", default=None, metavar="SIZE",
                    help="refuse a tuning run estimated to hold more, before compiling: bytes or a size such as "
                         "2GiB (default: $MRMJAX_MEMORY_BUDGET, else half the available memory)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config, memory_budget=args.memory_budget)
    run(cfg, pathlib.Path(args.out), resume=args.resume)
    return 0


def run(cfg: TuneConfig, out: pathlib.Path, *, resume: bool = False) -> dict:
    """What ``mrmjax tune`` does once the file is read: tune, evaluate on the
    held-out set, write ``evaluation.json``, ``tuned.toml``, the figures and
    ``index.html`` into ``out``; returns the ``evaluation.json`` body."""
    out = pathlib.Path(out)
    t0, c0 = time.perf_counter(), time.process_time()
    res = tune(cfg, out, resume=resume, log=lambda s: print(s, file=sys.stderr, flush=True))
    tuned_gains = {k: float(jnp.exp(v)) for k, v in res["theta"].items()}
    ev = cfg.evaluation
    k_held = jax.random.PRNGKey(ev["seed"])
    held, keys = draw_states(cfg, cfg.base.params, k_held, ev["n"]), draw_keys(cfg, k_held, ev["n"])
    print(f"evaluating on {ev['n']} held-out scenarios over {ev['horizon']:g} s ...", file=sys.stderr, flush=True)
    paper = evaluate_gains(cfg, cfg.base.params.gains.replace(), held, float(ev["horizon"]), keys)
    tuned = evaluate_gains(cfg, gains_from(res["theta"], cfg.base.params.gains), held, float(ev["horizon"]), keys)
    figs = _plots(out, res["history"], paper, tuned, res["validation"], _base_label(cfg))
    strip = lambda r: {k: v for k, v in r.items() if not k.startswith("_")}
    report = {"paper": strip(paper), "tuned": strip(tuned),
              "paper_gains": {k: float(getattr(cfg.base.params.gains, k)) for k in cfg.tune},
              "tuned_gains": tuned_gains, "law": cfg.base.params.law.name,
              "fixed_gains": {k: float(cfg.base.params.gains[k]) for k in cfg.base.params.law.gain_names
                              if k not in cfg.tune},  # the law's other gains, as the base scenario has them
              "evaluation_horizon": float(ev["horizon"]),
              "training_horizon": cfg.horizon, "figures": figs,
              "base_gains": _base_label(cfg)}  # what the "paper" entries hold
    if paper["ise_mean"] and tuned["ise_mean"]:
        report["ise_mean_ratio"] = tuned["ise_mean"] / paper["ise_mean"]
    if paper["peak_torque_max"] and tuned["peak_torque_max"]:
        report["peak_torque_ratio"] = tuned["peak_torque_max"] / paper["peak_torque_max"]
    v = cfg.validation
    report["validation"] = {
        "n": v["n"], "seed": v["seed"], "program": v["program"], "horizon": float(v.get("horizon", cfg.horizon)), "every": v["every"],
        "kept_after_steps": res["best"]["after_steps"] if res["best"] else len(res["history"]),
        "rule": "lowest ISE mean among entries with no non-finite run and a peak torque ≤ the starting gains'"
        if res["best"] else "validation off (every = 0): the last step's gains",
        "history": [{k: x for k, x in e.items() if k != "theta"} for e in res["validation"]]}
    # this process's wall and CPU seconds (tuning, validation, evaluation; compilation included)
    report["timing"] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    (out / "evaluation.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "tuned.toml").write_text(_fragment(cfg, tuned_gains, out))
    from mrmjax._report_html import tune_page

    tune_page(out, config_dict(cfg), report, res["history"])
    print(json.dumps({k: report[k] for k in ("paper_gains", "tuned_gains")}, indent=1))
    for k in ("ise_mean", "ise_max", "settle_time_median", "peak_torque_max", "nonfinite_fraction"):
        print(f"{k:>20}: {report['base_gains']} {paper[k]}  tuned {tuned[k]}")
    kept = "the best on validation" if res["best"] else "the last step's (validation off)"
    print(f"tuned gains: {kept}, after {report['validation']['kept_after_steps']} of "
          f"{len(res['history'])} steps; {report['timing']['wall_s']:.0f} s wall, {report['timing']['cpu_s']:.0f} s CPU")
    print(f"wrote {out}/evaluation.json, tuned.toml, index.html, {', '.join(figs)}")
    return report
