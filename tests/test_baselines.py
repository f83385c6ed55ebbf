"""The baselines of spec section 12, each checked against a derivation of its
own, not its code: ``cheah2006``'s Lyapunov rate along a rollout,
``sign_estimator``'s finite-time convergence against a bound derived here,
``informed29``'s torque and rates against a NumPy implementation of
(26)-(30) with ``v̂ = Ẋ0``; each runs sampled with delay and loss and under
the tuner's gradient; and the scenario keys' errors."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax import laws, tune

GENTLE = str(pathlib.Path(__file__).parent / "data" / "gentle_sim2.toml")  # arms near X0(0), |det Ĵ| > 0.85
BASELINES = {"informed29": {"controller": "informed29"}, "cheah2006": {"controller": "cheah2006"},
             "sign_estimator": {"observer": "sign_estimator"}}


# -- cheah2006: dV/dt = −K_v |Ĵ q̇ − Ẋ0|² − a K_p |ΔX|² ------------------------------------------------
def test_cheah2006_lyapunov_rate_along_a_rollout():
    """V_i = ½ sᵀ M s + ½ ã_dᵀ L_d⁻¹ ã_d + ½ ã_kᵀ L_k⁻¹ ã_k + ½ (K_p + a K_v) |ΔX|² with the TRUE
    M, a_k, a_d (written here from the robot model, not the law), differentiated
    along the field's rates (whose q̈ is the true plant's) at every saved state
    of a rollout that stays out of the damped zone: its rate is
    −K_v |Ĵ q̇ − Ẋ0|² − a K_p |ΔX|² per agent, to 1e-6."""
    g = dict(a=1.5, kp=12.0, kv=7.0, gamma_d=2.0, gamma_k=0.3)  # distinct, so a swap shows
    sc = mrmjax.load_scenario(GENTLE, overrides={"controller": "cheah2006", "gains": g})
    p, s0 = sc.params, sc.state0
    assert p.law.name == "cheah2006" and p.law.informed and not p.law.messages
    sol = mrmjax.simulate(p, s0, 0.4, save_every=0.05, integrator=mrmjax.RK4(dt=1e-3))
    assert not bool(sol.health.nonfinite)
    assert float(jnp.min(sol.health.min_w)) > float(p.w0)  # the inverse exact all along
    robot, a_k, a_d, n = p.robot, p.a_k, p.a_d, p.n_agents

    def lyapunov(q, qd, ahat_d, ahat_k, t):
        x0, xd0 = p.leader.derivatives(t, 1)[:2]
        out = []
        for i in range(n):
            dx = robot.forward_kinematics(q[i], a_k[i]) + p.base[i] - x0
            s = qd[i] - jnp.linalg.solve(robot.jacobian(q[i], ahat_k[i]), xd0 - g["a"] * dx)
            ed, ek = ahat_d[i] - a_d[i], ahat_k[i] - a_k[i]
            out.append(0.5 * s @ robot.inertia(q[i], a_d[i]) @ s + 0.5 * ed @ ed / g["gamma_d"]
                       + 0.5 * ek @ ek / g["gamma_k"] + 0.5 * (g["kp"] + g["a"] * g["kv"]) * dx @ dx)
        return jnp.stack(out)

    def check(q, qd, ahat_d, ahat_k, t):
        s = s0.replace(q=q, qd=qd, ahat_d=ahat_d, ahat_k=ahat_k)
        d, _ = mrmjax.evaluate(p, s, t)
        v, dv = jax.jvp(lyapunov, (q, qd, ahat_d, ahat_k, t), (d.q, d.qd, d.ahat_d, d.ahat_k, jnp.ones_like(t)))
        x0, xd0 = p.leader.derivatives(t, 1)[:2]
        x, _ = mrmjax.measure(p, s)
        ev = jnp.einsum("nij,nj->ni", jax.vmap(robot.jacobian)(q, ahat_k), qd) - xd0
        want = -g["kv"] * jnp.sum(ev**2, -1) - g["a"] * g["kp"] * jnp.sum((x - x0) ** 2, -1)
        return v, dv, want

    ys = sol.ys
    v, dv, want = jax.jit(jax.vmap(check))(ys["q"], ys["qd"], ys["ahat_d"], ys["ahat_k"], sol.ts)
    np.testing.assert_allclose(np.asarray(dv), np.asarray(want), rtol=1e-6, atol=1e-9)
    assert np.all(np.asarray(want) < 0)
    assert np.all(np.diff(np.asarray(v).sum(-1)) < 0)  # and V falls between the saves


# -- sign_estimator: finite time ----------------------------------------------------------------------
def test_sign_estimator_reaches_the_leader_velocity_in_finite_time():
    """Graph (a) (ring, leader → 3, 4), Table 1's v̂(0), β = 2 > sup ‖Ẍ0‖_∞ = 0.5, the exact
    sgn, RK4 at 0.5 ms, the plant frozen. The bound (mrmjax/laws/sign_estimator.py):
    per task component c, V_c = ½ e_cᵀ H e_c gives e_c = 0 from
    T_c = √(e_c(0)ᵀ H e_c(0) / λmin(H)) / (β − γ_c) on (γ_c = sup |Ẍ0_c| = 0.5).
    Checked: every |v̂_i − Ẋ0|∞ is at the step's resolution (≤ 2 β h) from a
    time before max_c T_c on and stays there; before, it was not. Measured:
    1.92 s against the bound's 9.59 s (the bound takes the worst sign pattern)."""
    beta, h = 2.0, 5e-4
    sc = mrmjax.load_scenario("sim2", overrides={"controller": "observer", "observer": "sign_estimator",
                                                 "gains": {"beta": beta}})
    p, s0 = sc.params, sc.state0
    assert isinstance(p.law, laws.SignEstimator) and not p.law.drives and p.law.switched is None
    a, b = np.asarray(p.graph.adjacency), np.asarray(p.graph.leader_access)
    hmat = np.diag(a.sum(1) + b) - a
    lam = np.linalg.eigvalsh(hmat)[0]
    e0 = np.asarray(s0.vhat) - np.asarray(p.leader.derivatives(0.0, 1)[1])
    gamma = 0.5  # the circle's |Ẍ0_c| = 0.5 |cos t|, 0.5 |sin t|
    bound = max(np.sqrt(e0[:, c] @ hmat @ e0[:, c] / lam) / (beta - gamma) for c in range(2))
    horizon = 1.5 * bound
    save = 0.01
    horizon = round(horizon / save) * save
    sol = jax.jit(lambda s: mrmjax.rollout(p, s, horizon, save_every=save, integrator=mrmjax.RK4(dt=h)))(s0)
    err = np.max(np.abs(np.asarray(sol.ys["vhat"]) - np.asarray(sol.ys["Xd0"])[:, None]), axis=(1, 2))
    ts = np.asarray(sol.ts)
    tol = 2 * beta * h
    above = np.nonzero(err > tol)[0]
    reached = ts[above[-1] + 1]
    assert err[0] > 1.0 and reached <= bound, (reached, bound)
    assert np.all(err[ts >= reached] <= tol)
    np.testing.assert_array_equal(np.asarray(sol.ys["q"]), np.broadcast_to(np.asarray(s0.q), sol.ys["q"].shape))


# -- informed29: (26)-(30) with v̂ = Ẋ0, by hand -------------------------------------------------------
def _planar(q, qd, ak):
    l1, l2 = ak
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    x = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12])
    jac = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    yk = np.array([[-s1 * qd[0], -s12 * (qd[0] + qd[1])], [c1 * qd[0], c12 * (qd[0] + qd[1])]])
    return x, jac, yk


def _yd(q, qd, qdr, qddr):
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    return np.array([[qddr[0], c2 * (2 * qddr[0] + qddr[1]) - s2 * (qd[1] * qdr[0] + (qd[0] + qd[1]) * qdr[1]), qddr[1]],
                     [0.0, c2 * qddr[0] + s2 * qd[0] * qdr[0], qddr[0] + qddr[1]]])


def test_informed29_against_a_derivation_of_its_own():
    """At a random state away from the singularity: τ, dâ_d/dt, dâ_k/dt of
    (26)-(30) with v̂_i = Ẋ0(t), dv̂_i/dt = Ẍ0(t), written in NumPy from spec
    sections 2 and 4, ``q̈_r`` by central differences of ``q̇_r`` along the
    motion (q + h q̇, â_k + h dâ_k/dt, Ẋ0(t + h), e + h ė)."""
    g = dict(k4=4.0, alpha=13.0, gamma1=2.5, gamma2=0.7)
    sc = mrmjax.load_scenario("sim2", overrides={"controller": "informed29", "gains": g})
    p = sc.params
    assert p.law.name == "informed29" and p.law.gain_names == ("k4", "alpha", "gamma1", "gamma2")
    assert mrmjax.implementation(p) is None and "vhat" not in sc.state0.fields
    rng = np.random.default_rng(7)
    n = p.n_agents
    q = np.stack([rng.uniform(-1, 1, n), rng.choice([-1, 1], n) * rng.uniform(0.9, 2.2, n)], -1)
    qd, ak = rng.uniform(-1, 1, (n, 2)), np.array([1.1, 0.9]) + rng.uniform(-0.05, 0.05, (n, 2))
    ad = np.array([4.0, 0.5, 0.5]) + rng.uniform(-0.2, 0.2, (n, 3))
    t = 0.9
    s = sc.state0.replace(q=jnp.asarray(q), qd=jnp.asarray(qd), ahat_k=jnp.asarray(ak), ahat_d=jnp.asarray(ad))
    d, aux = jax.jit(mrmjax.evaluate)(p, s, jnp.asarray(t))
    assert float(jnp.min(aux.w)) > float(p.w0)

    a, b, a_true = np.asarray(p.graph.adjacency), np.asarray(p.graph.leader_access), np.asarray(p.a_k)
    lead = lambda t_: np.asarray(p.leader.derivatives(t_, 2))
    x0, xd0, xdd0 = lead(t)
    meas = [_planar(q[i], qd[i], a_true[i]) for i in range(n)]
    x = np.stack([m[0] for m in meas])
    xd = np.stack([m[1] @ qd[i] for i, m in enumerate(meas)])
    cons = lambda z, z0: a.sum(1)[:, None] * z - a @ z + b[:, None] * (z - z0)
    e, de = cons(x, x0), cons(xd, xd0)
    tau, dad, dak = np.zeros((n, 2)), np.zeros((n, 3)), np.zeros((n, 2))
    for i in range(n):
        _, jh, yk = _planar(q[i], qd[i], ak[i])
        dak[i] = -g["gamma2"] * yk.T @ (yk @ ak[i] - xd[i])
        qdr_at = lambda hh: np.linalg.solve(_planar(q[i] + hh * qd[i], qd[i], ak[i] + hh * dak[i])[1],
                                            lead(t + hh)[1] - g["k4"] * (e[i] + hh * de[i]))
        hh = 1e-5
        qdr, qddr = qdr_at(0.0), (qdr_at(hh) - qdr_at(-hh)) / (2 * hh)
        r = qd[i] - qdr
        yd = _yd(q[i], qd[i], qdr, qddr)
        tau[i] = yd @ ad[i] - g["alpha"] * r
        dad[i] = -g["gamma1"] * yd.T @ r
    np.testing.assert_allclose(np.asarray(aux.tau), tau, rtol=1e-7, atol=1e-7 * np.abs(tau).max())
    np.testing.assert_allclose(np.asarray(d.ahat_d), dad, rtol=1e-7, atol=1e-7 * np.abs(dad).max())
    np.testing.assert_allclose(np.asarray(d.ahat_k), dak, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(d.q), qd)


# -- every baseline: sampled with delay and loss, and under the tuner's gradient -------------------------
@pytest.mark.parametrize("name", list(BASELINES))
def test_baseline_runs_sampled_with_delay_and_loss(name):
    imp = {"control_period": 1e-3, "substeps": 2, "delay": 1, "loss": 0.2, "leader_delay": 1, "seed": 5}
    sc = mrmjax.load_scenario(GENTLE, overrides={**BASELINES[name], "implementation": imp, "horizon": 0.05,
                                                 "save_every": 0.01})
    law = sc.params.law
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, save_every=sc.save_every)
    assert not bool(sol.health.nonfinite) and bool(jnp.all(jnp.isfinite(sol.ys["tau"])))
    assert ("vhat" in sol.ys) == (name == "sign_estimator")
    assert float(jnp.max(jnp.abs(sol.ys["tau"][-1]))) > 0
    assert set(law.messages) == ({"X", "Xd", "vhat"} if name == "sign_estimator" else
                                 {"X", "Xd"} if name == "informed29" else set())


TUNED = {"informed29": "k4", "cheah2006": "kp", "sign_estimator": "beta"}


@pytest.mark.parametrize("name", list(BASELINES))
def test_baseline_tuner_gradient_matches_central_differences(name, tmp_path):
    """The tuner's training loss (its scenario loaded through ``mrmjax.tune.load_config``, whose
    ``tune`` names are the law's; the sign smoothed with ``sign_eps = 0.05`` as the
    tuner does) over 0.1 s of RK4 from a gentle start: ``jax.grad`` in one gain's
    log against central differences, one compiled program."""
    path = tmp_path / f"{name}.toml"
    line = {"controller": f'controller = "{BASELINES[name].get("controller")}"',
            "observer": f'observer = "{BASELINES[name].get("observer")}"'}
    path.write_text(f'extends = "{GENTLE}"\n' + "\n".join(line[k] for k in BASELINES[name]) + "\n")
    gain = TUNED[name]
    cfg = tune.load_config({"scenario": str(path), "tune": [gain], "horizon": 0.1, "save_every": 0.01,
                            "integrator": {"dt": 1e-3, "schedule": []}, "optimizer": {"batch": 1},
                            "validation": {"every": 0}})
    assert gain in cfg.base.params.law.gain_names
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(1), 1)
    loss = tune.make_loss(cfg, cfg.horizon, cfg.integrator, cfg.save_every)
    vg = jax.jit(jax.value_and_grad(lambda th: loss({gain: th}, states)[0]))
    x = jnp.log(getattr(cfg.base.params.gains, gain))
    _, grad = vg(x)
    step = 1e-4
    fd = (float(vg(x + step)[0]) - float(vg(x - step)[0])) / (2 * step)
    assert float(grad) != 0.0 and float(grad) == pytest.approx(fd, rel=1e-5)


# -- scenario keys -------------------------------------------------------------------------------------
def test_baseline_scenario_errors():
    err = mrmjax.ScenarioError
    with pytest.raises(err, match=r"cheah2006 has no gain 'k4'; its gains are a, kp, kv, gamma_d, gamma_k"):
        mrmjax.load_scenario("sim2", overrides={"controller": "cheah2006", "gains": {"k4": 1.0}})
    with pytest.raises(err, match=r"informed29 has no gain 'k1'; its gains are k4, alpha, gamma1, gamma2"):
        mrmjax.load_scenario("sim2", overrides={"controller": "informed29", "gains": {"k1": 1.0}})
    with pytest.raises(err, match=r"sign_estimator\+c29 has no gain 'k1'; its gains are beta, k4, alpha, gamma1, gamma2"):
        mrmjax.load_scenario("sim2", overrides={"observer": "sign_estimator", "gains": {"k1": 1.0}})
    with pytest.raises(err, match=r"observer = 'sliding' is unknown; choose one of observer, sign_estimator"):
        mrmjax.load_scenario("sim2", overrides={"observer": "sliding"})
    with pytest.raises(err, match=r"controller = 'cheah2006' takes no estimator"):
        mrmjax.load_scenario("sim2", overrides={"controller": "cheah2006", "observer": "sign_estimator"})
    with pytest.raises(err, match=r"'observer' must be an estimator's name \(observer, sign_estimator\) or a table"):
        mrmjax.load_scenario("sim2", overrides={"observer": 3})


def test_sign_estimator_scenario_extends_sim2():
    """``observer = "sign_estimator"`` in a file extending sim2 drops (8)'s k1, k2, k3;
    its law's name resolves back (``Params.replace``), and an override of
    ``observer.sign_eps`` (the tuner's) smooths it without changing it."""
    root = pathlib.Path(__file__).resolve().parents[1]
    sc = mrmjax.load_scenario(root / "examples" / "sign_estimator.toml")
    p = sc.params
    assert p.controller == "sign_estimator+c29" and isinstance(p.law.estimator, laws.SignEstimator)
    assert sorted(p.gains) == sorted(("beta", "k4", "alpha", "gamma1", "gamma2"))
    assert p.replace(sign_eps=0.1).law.estimator == laws.SignEstimator(sign_eps=0.1)
    assert laws.resolve(p.controller) == p.law
    smooth = mrmjax.load_scenario(root / "examples" / "sign_estimator.toml",
                                  overrides={"observer": {"sign_eps": 0.05}}).params.law
    assert smooth.estimator == laws.SignEstimator(sign_eps=0.05) and smooth.name == p.law.name
    assert laws.resolve("informed29").gain_names == laws.MeasuredVelocity.gain_names
    assert set(laws.driving_controllers()) >= {"informed29", "cheah2006"}
