"""Sampled-data execution (spec section 10): the laws at a control period,
forward-Euler updates, zero-order hold, sensor noise and quantization,
per-edge delay and packet loss. References: the continuous rollout (T_s → 0),
SciPy for the plant under a held torque, NumPy loops for the sampled observer
and the network, hand computations of one sample."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mrmjax
from mrmjax.solvers._sampled import SamplingError, communicate, initial_comms, random_draws, sampling, sense, sensor_noise
from mrmjax.solvers._field import system_for
from mrmjax._scenario import ScenarioError
from mrmjax.network._system import Readings, evaluate_generic

GENTLE = "tests/data/gentle_sim2.toml"
EXAMPLE = "examples/gentle_1khz.toml"
#: Per agent and joint, all distinct; on GENTLE some samples exceed them and others not.
LIMITS = [[35.0, 50.0], [25.0, 40.0], [60.0, 51.0], [50.0, 30.0]]
PERIODS = (5e-4, 2.5e-4, 1.25e-4)
HORIZON = 0.024


def _assert_same_bits(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


# -- T_s → 0, zero-order hold, one sample by hand, saturation ------------------------------
def _smooth(**imp):
    """GENTLE with the smooth sign (a unique, smooth solution) and torque limits
    present (infinite: none bind), so one program serves bound and free limits."""
    over = {"observer": {"sign_eps": 0.05}, "horizon": HORIZON, "save_every": HORIZON,
            "implementation": {"tau_max": 1e300, **imp}}
    return mrmjax.load_scenario(GENTLE, overrides=over)


def _half_saves(period):
    """Saved every half period (two plant sub-steps per sample, one per save)."""
    return jax.jit(lambda p, s: mrmjax.rollout(p, s, HORIZON, save_every=period / 2))


@pytest.fixture(scope="module")
def periods():
    out = {}
    for period in PERIODS:
        sc = _smooth(control_period=period, substeps=2)
        out[period] = (sc, _half_saves(period), _half_saves(period)(sc.params, sc.state0))
    return out


def test_converges_to_the_continuous_rollout_at_first_order(periods):
    """Errors against continuous RK4 at 1e-4 s halve with the period (forward
    Euler and the hold are first order), in every leaf; every sample lands
    on k T_s."""
    sc = _smooth()
    ref = jax.jit(lambda p, s: mrmjax.rollout(p, s, HORIZON, save_every=HORIZON, integrator=mrmjax.RK4(dt=1e-4)))(
        sc.params, sc.state0)
    errs = []
    for period in PERIODS:
        sc_p, _, sol = periods[period]
        n = round(HORIZON / period)
        np.testing.assert_array_equal(sol.ts, np.arange(2 * n + 1) * (period / 2))
        lead = jax.vmap(lambda t: sc.params.leader.derivatives(t, 0)[0])(jnp.arange(n + 1) * period)
        np.testing.assert_allclose(sol.ys["X0"][::2], lead, rtol=0, atol=1e-15)
        assert not bool(sol.health.nonfinite) and int(sol.health.accepted_steps) == 2 * n
        errs.append({k: np.abs(np.asarray(getattr(sol.final, k)) - np.asarray(getattr(ref.final, k))).max()
                     for k in ("q", "qd", "vhat", "xi", "ahat_d", "ahat_k")})
    for k in errs[0]:
        ratios = [a[k] / b[k] for a, b in zip(errs, errs[1:])]
        assert all(1.8 < r < 2.3 for r in ratios), (k, [e[k] for e in errs], ratios)
    assert errs[-1]["q"] < 1e-3


def _plant_rates(theta, tau):
    """The paper's arm (spec section 2) in NumPy: q̈ = M⁻¹ (τ − C q̇), G = 0."""
    def f(_, y):
        q1, q2, qd1, qd2 = y
        c2, s2 = np.cos(q2), np.sin(q2)
        m = np.array([[theta[0] + 2 * theta[1] * c2, theta[2] + theta[1] * c2], [theta[2] + theta[1] * c2, theta[2]]])
        c = np.array([[-theta[1] * s2 * qd2, -theta[1] * s2 * (qd1 + qd2)], [theta[1] * s2 * qd1, 0.0]])
        return np.concatenate([[qd1, qd2], np.linalg.solve(m, tau - c @ np.array([qd1, qd2]))])
    return f


def test_zero_order_hold_saturation_and_first_sample(periods):
    """With limits that bind: τ saved at the half sample is the one commanded
    at the sample, clipped it drives the plant (SciPy from each sample's state
    under the held torque); the saturated fraction is the
    count of saturated samples; the first sample's updates are one Euler step
    of the continuous field's rates."""
    period = PERIODS[0]
    sc, run, _ = periods[period]
    p = sc.params.replace(tau_max=jnp.asarray(LIMITS))
    sol = run(p, sc.state0)
    tau, q, qd = (np.asarray(sol.ys[k]) for k in ("tau", "q", "qd"))
    n = round(HORIZON / period)
    held = tau[:-1:2]  # τ_k commanded at t_k, k = 0..n-1
    np.testing.assert_array_equal(tau[1::2], held)  # and still at t_k + T/2
    assert np.all(np.abs(np.diff(held, axis=0)).max(axis=(1, 2)) > 1e-3)
    lim = np.asarray(LIMITS)
    applied = np.asarray(sol.ys["tau_applied"])
    np.testing.assert_array_equal(applied, np.clip(tau, -lim, lim))
    count = (np.abs(held) > lim).any(-1).mean(0)
    assert np.all((count > 0) & (count < 1)) and len(set(count.tolist())) > 2, count
    np.testing.assert_allclose(sol.health.saturated, count, rtol=1e-12)
    np.testing.assert_allclose(sol.health.peak_torque, np.abs(held).max(axis=(0, 2)), rtol=1e-15)
    theta = np.asarray(p.a_d)
    for k in (0, 3, n - 1):
        for i in range(4):
            y0 = np.concatenate([q[2 * k, i], qd[2 * k, i]])
            ivp = solve_ivp(_plant_rates(theta[i], np.clip(held[k, i], -lim[i], lim[i])), (0, period), y0,
                            t_eval=[period / 2, period], rtol=1e-12, atol=1e-12, method="DOP853")
            got = np.stack([np.concatenate([q[2 * k + j, i], qd[2 * k + j, i]]) for j in (1, 2)], -1)
            np.testing.assert_allclose(got, ivp.y, rtol=0, atol=1e-8 * (1 + np.abs(ivp.y).max()))
    cont = p.replace(sampling=None)
    rates, aux = jax.jit(mrmjax.evaluate)(cont, sc.state0, jnp.asarray(0.0))
    np.testing.assert_allclose(tau[0], aux.tau, rtol=1e-12, atol=1e-12)
    for k in ("vhat", "ahat_d", "ahat_k"):
        expected = np.asarray(getattr(sc.state0, k)) + period * np.asarray(getattr(rates, k))
        np.testing.assert_allclose(sol.ys[k][2], expected, rtol=1e-12, atol=1e-13, err_msg=k)
        assert np.abs(expected - np.asarray(getattr(sc.state0, k))).max() > 1e-8


# -- the network: delay and loss -----------------------------------------------------------
RING = {"edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leader_access": [3, 4]}
PATH = {"edges": [[1, 2], [2, 3], [3, 4], [1, 3, 0.5]], "leader_access": [1], "leader_weight": 2.0}
#: Distinct delays on the ring's and the path's edges (row i, column j: i ← j).
DELAY = [[0, 1, 2, 3], [2, 0, 1, 0], [1, 3, 0, 2], [1, 0, 2, 0]]
T_OBS, K_OBS, SAVE_OBS = 1e-3, 12, 3e-3
LEADER_DELAY = [3, 0, 2, 1]


def _observer_loop(sc, delay, lost):
    """The sampled observer (8)-(9) by hand: Euler steps of T; the graph in
    force at t_k; agent i sums m_ij = v̂_j sent at k − d_ij (v̂_j(0) before
    that), or v̂_j(0) for ever on a lost edge, and takes Ẋ0 of
    t_{k − LEADER_DELAY[i]} (of 0 before). Returns v̂ at every sample."""
    g = sc.params.gains
    k1, k2, k3 = float(g.k1), float(g.k2), float(g.k3)
    graph = sc.params.graph
    adj, acc, times = (np.asarray(a) for a in (graph.adjacency, graph.leader_access, graph.times))
    lead = sc.params.leader
    v, xi = np.asarray(sc.state0.vhat).copy(), np.zeros((4, 2))
    hist = [v.copy()]
    for k in range(K_OBS):
        t = k * T_OBS
        g_k = int(np.sum(times <= t))
        a, b = adj[g_k], acc[g_k]
        vbar = np.zeros((4, 2))
        for i in range(4):
            t_i = max(k - LEADER_DELAY[i], 0) * T_OBS
            xd0 = np.array([-float(lead.radius) * np.sin(t_i), float(lead.radius) * np.cos(t_i)])
            for j in range(4):
                if a[i, j] > 0:
                    m = hist[0][j] if (i, j) in lost or k < delay[i][j] else hist[k - delay[i][j]][j]
                    vbar[i] += a[i, j] * (v[i] - m)
            vbar[i] += b[i] * (v[i] - xd0)
        v, xi = v + T_OBS * (-(k1 + 1) * v - xi), xi + T_OBS * (k2 * vbar + k3 * np.sign(vbar))
        hist.append(v.copy())
    return np.array(hist), xi


def test_delay_loss_and_switching_against_a_hand_loop():
    """Simulation 1 (a)'s observer at 1 kHz on a schedule (ring, then a weighted
    path from 6 ms), per-edge delays of 0-3 samples, the leader's of 0-3 per
    agent, agent 1 losing every
    message of agent 2: each saved v̂ and the final ξ are those of the NumPy
    loop; loss 0 given equals no loss given, bit for bit; without the lost
    edge the result moves; a vmap over loss matrices gives each member's run;
    float32 runs."""
    over = lambda **imp: {"graph": {"schedule": [RING, {"start": 6e-3, **PATH}]}, "horizon": K_OBS * T_OBS,
                          "save_every": SAVE_OBS, "implementation": {"control_period": T_OBS, "delay": DELAY,
                                                                                  "leader_delay": LEADER_DELAY, **imp}}
    lossy = mrmjax.load_scenario("sim1a", overrides=over(loss=0.0))
    plain = mrmjax.load_scenario("sim1a", overrides=over())
    run = jax.jit(lambda p, s: mrmjax.rollout(p, s, K_OBS * T_OBS, save_every=SAVE_OBS))
    lost = np.zeros((4, 4))
    lost[0, 1] = 1.0
    for loss, edges in ((np.zeros((4, 4)), ()), (lost, ((0, 1),))):
        p = lossy.params.replace(sampling=lossy.params.sampling.replace(loss=jnp.asarray(loss)))
        sol = run(p, lossy.state0)
        hist, xi = _observer_loop(lossy, DELAY, edges)
        np.testing.assert_allclose(sol.ys["vhat"], hist[::3], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(sol.final.xi, xi, rtol=1e-12, atol=1e-13)
        if not edges:
            _assert_same_bits(run(plain.params, plain.state0), sol)
            free = sol
    assert np.abs(np.asarray(sol.final.vhat) - np.asarray(free.final.vhat))[0].max() > 1e-6
    wrong, _ = _observer_loop(lossy, np.zeros((4, 4), int), ())
    assert np.abs(wrong[-1] - hist[-1]).max() > 1e-6  # the delays matter at this horizon
    # vmap over the two loss matrices: each member its own run; float32: the loop to float32's accuracy.
    batch = lossy.params.replace(sampling=lossy.params.sampling.replace(loss=jnp.stack([jnp.zeros((4, 4)), lost])))
    none = lambda tree: jax.tree.map(lambda _: None, tree)
    axes = none(lossy.params).replace(sampling=none(lossy.params.sampling).replace(loss=0))
    one_run = lambda p_: mrmjax.rollout(p_, lossy.state0, K_OBS * T_OBS, save_every=SAVE_OBS)
    both = jax.jit(jax.vmap(one_run, in_axes=(axes,)))(batch)
    for m, one in enumerate((free, sol)):
        np.testing.assert_allclose(both.ys["vhat"][m], one.ys["vhat"], rtol=1e-14, atol=1e-14)
    single = mrmjax.load_scenario("sim1a", dtype=jnp.float32, overrides=over(loss=0.0))
    got = run(single.params, single.state0)
    assert got.ys["vhat"].dtype == jnp.float32
    np.testing.assert_allclose(got.ys["vhat"], _observer_loop(lossy, DELAY, ())[0][::3], rtol=0, atol=2e-5)


def test_communicate_delivers_each_message_d_samples_later():
    """The network alone, 40 samples of distinct messages: agent i holds j's
    message of sample k − d_ij (sample 0's before), on a lossy edge the last
    that arrived (where the uniform draw u_ij ≥ p_ij)."""
    n, steps = 4, 40
    delay = np.array(DELAY)
    loss = np.array([[0, 0.5, 0, 1], [0, 0, 0.3, 0], [0.9, 0, 0, 0], [0, 0, 0, 0]])
    smp = sampling(n, "c29", 1e-3, delay=delay.tolist(), loss=loss.tolist(), seed=5)
    adj = jnp.asarray(np.random.default_rng(1).uniform(0.5, 2.0, (n, n)) * (1 - np.eye(n)))
    graph = mrmjax.Graph(adj, jnp.zeros(n))
    msgs = np.random.default_rng(2).normal(size=(steps, n, 3))
    us = np.random.default_rng(3).uniform(size=(steps, n, n))

    def step(c, k):
        c, heard = communicate(smp, graph, c, {"m": jnp.asarray(msgs)[k]}, k, jnp.asarray(us)[k])
        return c, (heard["m"], c.last["m"])

    c0 = initial_comms(smp, {"m": jnp.asarray(msgs[0])})
    _, (heard, last) = jax.jit(lambda c: jax.lax.scan(step, c, jnp.arange(steps)))(c0)
    ref = np.broadcast_to(msgs[0][None], (n, n, 3)).copy()
    arrivals = 0
    for k in range(steps):
        for i in range(n):
            for j in range(n):
                if us[k, i, j] >= loss[i, j]:
                    ref[i, j] = msgs[max(k - delay[i, j], 0)][j]
                    arrivals += loss[i, j] == 0.5
        np.testing.assert_array_equal(last[k], ref, err_msg=f"sample {k}")
        np.testing.assert_allclose(heard[k], np.einsum("ij,ijn->in", np.asarray(adj), ref), rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(last[-1][0, 3], msgs[0][3])  # loss 1: only the value at t = 0
    assert 0 < arrivals < steps


def test_c43_exact_filters_and_delayed_messages_by_hand():
    """Controller (43) (general path) with the exact filter update and one
    sample of delay everywhere, two samples of 1e-4 s (a save that asks for
    the held torque): each an Euler step of the field's rates, and its
    torque, with the neighbours' terms summed here by hand from
    sample 0's v̂_j, X_j, Ĵ_j q̇_j (W exactly (1 − e^{−λ1 T}) Y_k, z exactly
    towards X)."""
    period = 1e-4
    sc = mrmjax.load_scenario("sim3", overrides={"horizon": 2 * period, "save_every": period, "implementation": {
        "control_period": period, "substeps": 1, "delay": 1, "filter_update": "exact"}})
    p, s0 = sc.params, sc.state0
    def save(params, state, t, tau=None):  # asks for the held torque
        return state, tau

    sol = jax.jit(lambda p, s: mrmjax.rollout(p, s, 2 * period, save_every=period, save=save))(p, s0)
    states, taus = sol.ys
    s1 = jax.tree.map(lambda a: a[1], states)
    cont = p.replace(sampling=None)
    measure = jax.jit(mrmjax.measure)
    adj = np.asarray(p.graph.adjacency)

    def messages(s):  # v̂, X, Ĵ q̇ of every agent, by hand for the paper's arm
        q, qd, ak = np.asarray(s.q), np.asarray(s.qd), np.asarray(s.ahat_k)
        s1_, s12, c1, c12 = np.sin(q[:, 0]), np.sin(q.sum(1)), np.cos(q[:, 0]), np.cos(q.sum(1))
        jq = np.stack([-ak[:, 0] * s1_ * qd[:, 0] - ak[:, 1] * s12 * qd.sum(1),
                       ak[:, 0] * c1 * qd[:, 0] + ak[:, 1] * c12 * qd.sum(1)], -1)
        return {"vhat": np.asarray(s.vhat), "X": np.asarray(measure(p, s)[0]), "Xhatd": jq}

    rates_with = jax.jit(lambda s_, t_, r: evaluate_generic(cont, s_, t_, None, r))

    def field(s, t, sent):  # the field's rates with the neighbours' terms Σ_j a_ij m_j of the messages `sent`
        heard = {k: jnp.asarray(adj @ v) for k, v in sent.items()}
        x, xd = measure(p, s)
        return rates_with(s, t, Readings(x, xd, heard))

    msgs0 = messages(s0)
    rates, aux0 = field(s0, jnp.asarray(0.0), msgs0)
    np.testing.assert_allclose(taus[0], aux0.tau, rtol=1e-12, atol=1e-9)
    lam = float(p.gains.lambda1)
    q, qd = np.asarray(s0.q), np.asarray(s0.qd)
    s1_, s12 = np.sin(q[:, 0]), np.sin(q.sum(1))
    c1, c12 = np.cos(q[:, 0]), np.cos(q.sum(1))
    yk = np.stack([np.stack([-s1_ * qd[:, 0], -s12 * qd.sum(1)], -1), np.stack([c1 * qd[:, 0], c12 * qd.sum(1)], -1)], 1)
    np.testing.assert_allclose(s1.W, -np.expm1(-lam * period) * yk, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(s1.z, s0.z)  # z(0) = X(0): the filter starts at rest
    for k in ("vhat", "xi", "ahat_d", "ahat_k", "qd_mr"):
        np.testing.assert_allclose(getattr(s1, k), np.asarray(getattr(s0, k)) + period * np.asarray(getattr(rates, k)),
                                   rtol=1e-12, atol=1e-12, err_msg=k)
    # Sample 1: the neighbours' terms are sample 0's messages.
    rates1, aux1 = field(s1, jnp.asarray(period), msgs0)
    np.testing.assert_allclose(taus[1], aux1.tau, rtol=1e-12, atol=1e-9)
    x1 = np.asarray(measure(p, s1)[0])
    s2 = sol.final
    for k in ("vhat", "xi", "ahat_d", "ahat_k", "qd_mr"):
        np.testing.assert_allclose(getattr(s2, k), np.asarray(getattr(s1, k)) + period * np.asarray(getattr(rates1, k)),
                                   rtol=1e-11, atol=1e-11, err_msg=k)
    np.testing.assert_allclose(s2.z, np.asarray(s1.z) - np.expm1(-lam * period) * (np.asarray(x1) - np.asarray(s1.z)),
                               rtol=1e-13, atol=1e-15)
    undelayed, _ = field(s1, jnp.asarray(period), messages(s1))
    assert np.abs(np.asarray(undelayed.qd_mr) - np.asarray(rates1.qd_mr)).max() > 1e-3


def test_closed_form_reads_what_the_general_path_reads():
    """Controller (29) on the paper's arm: the closed form and the general
    pipeline, given the same readings (sensed X, Ẋ off the state's, received
    neighbour sums and per-agent leader values of their own), give the same
    rates and torque; and the readings move them."""
    sc = mrmjax.load_scenario(GENTLE)
    p, s0 = sc.params, sc.state0
    rng = np.random.default_rng(7)
    x, xd = (np.asarray(a) for a in jax.jit(mrmjax.measure)(p, s0))
    noisy = lambda a, scale: jnp.asarray(a + scale * rng.normal(size=a.shape))
    adj = np.asarray(p.graph.adjacency)
    heard = {"vhat": noisy(adj @ np.asarray(s0.vhat), 0.3), "X": noisy(adj @ x, 0.1), "Xd": noisy(adj @ xd, 0.2)}
    lead = np.asarray(p.leader.derivatives(0.0, 1))
    readings = Readings(noisy(x, 0.05), noisy(xd, 0.1), heard, (noisy(np.tile(lead[0], (4, 1)), 0.1),
                                                                 noisy(np.tile(lead[1], (4, 1)), 0.1)))
    both = jax.jit(lambda p_, s, r: (system_for(p_).state.rates(s, jnp.asarray(0.0), None, r),
                                    evaluate_generic(p_, s, jnp.asarray(0.0), None, r),
                                    evaluate_generic(p_, s, jnp.asarray(0.0))))
    (closed, aux_c), (generic, aux_g), (plain, aux_p) = both(p, s0, readings)
    np.testing.assert_allclose(aux_c.tau, aux_g.tau, rtol=1e-11, atol=1e-9)
    assert np.abs(np.asarray(aux_c.tau) - np.asarray(aux_p.tau)).max() > 1.0
    for k in ("vhat", "xi", "ahat_d", "ahat_k"):
        np.testing.assert_allclose(getattr(closed, k), getattr(generic, k), rtol=1e-11, atol=1e-10, err_msg=k)
        if k != "vhat":  # dv̂/dt = −(k1 + 1) v̂ − ξ reads nothing
            assert np.abs(np.asarray(getattr(closed, k)) - np.asarray(getattr(plain, k))).max() > 1e-6, k


# -- sensors ------------------------------------------------------------------------------------
STDS = {"noise_q": 1e-3, "noise_dq": 2e-3, "noise_X": 3e-3, "noise_dX": 4e-3}


def test_noise_statistics_and_what_the_sensors_read():
    """2000 samples of 4 agents: each signal's standard deviation within 5 %
    (distinct per signal), zero mean, no correlation across signals, agents or
    samples; sense() adds exactly that noise to the true X, Ẋ, q̇, and
    quantizes q + noise to the encoder's step."""
    delta = 1e-3
    smp = sampling(4, "c29", 1e-3, **STDS, quantization_q=delta, seed=11)
    shapes = dict.fromkeys(STDS, (2,))
    sc = mrmjax.load_scenario(GENTLE)
    p = sc.params.replace(sampling=smp)

    @jax.jit
    def run(p):  # one program: 2000 samples' noise, what the sensors read at sample 7, the truth
        noise = lambda k: sensor_noise(p.sampling, random_draws(p.sampling, k, 4, (2, 2, 2, 2), jnp.float64)[1], shapes)
        draws = jax.vmap(noise)(jnp.arange(2000))
        return draws, sense(p, sc.state0, jnp.asarray(7)), mrmjax.measure(p, sc.state0)

    draw, (s, x, xd), (x_true, xd_true) = run(p)
    for name, std in STDS.items():
        a = np.asarray(draw[name])
        assert abs(a.std() / std - 1) < 0.05 and abs(a.mean()) < 0.05 * std, name
        z = a / std
        assert abs(np.mean(z[1:] * z[:-1])) < 0.05 and abs(np.mean(z[:, 0] * z[:, 1])) < 0.05, name
    z = {k: np.asarray(v) / STDS[k] for k, v in draw.items()}
    assert abs(np.mean(z["noise_q"] * z["noise_X"])) < 0.05 and abs(np.mean(z["noise_dq"] * z["noise_dX"])) < 0.05
    noise = jax.tree.map(lambda a: np.asarray(a[7]), draw)
    np.testing.assert_allclose(x, np.asarray(x_true) + noise["noise_X"], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(xd, np.asarray(xd_true) + noise["noise_dX"], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(s.qd, np.asarray(sc.state0.qd) + noise["noise_dq"], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(s.q, delta * np.round((np.asarray(sc.state0.q) + noise["noise_q"]) / delta), rtol=1e-15)
    assert np.abs(np.asarray(s.q) / delta - np.round(np.asarray(s.q) / delta)).max() < 1e-9


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    """``mrmjax simulate`` of the example (noise, quantization, delay, loss) over 20 ms."""
    from mrmjax import cli

    out = tmp_path_factory.mktemp("example")
    assert cli.main(["simulate", EXAMPLE, "--horizon", "0.02", "--no-figures", "--out", str(out)]) == 0
    return out


def test_example_simulates_and_seeds_reproduce(example_run):
    """The CLI's outputs on the usual grid; the same seed gives the same bits,
    another seed other bits, no noise other bits again; ``mrmjax check`` says
    no guarantee applies."""
    from mrmjax import cli

    lines, ok = cli.check_report(EXAMPLE)
    assert not ok and any(line.startswith("[n/a] sampled controller: T_s = 0.001 s") for line in lines)
    m = json.loads((example_run / "metrics.json").read_text())["gentle_1khz"]
    assert not m["nonfinite"] and m["accepted_steps"] == 20 * 4
    with np.load(example_run / "gentle_1khz.npz") as z:
        np.testing.assert_allclose(z["t"], [0.0, 0.01, 0.02])
        saved_x = z["X"]
    sc = mrmjax.load_scenario(EXAMPLE)
    run = lambda p: mrmjax.simulate(p, sc.state0, 0.02, save_every=0.01, integrator=sc.integrator)
    a, b = run(sc.params), run(sc.params)
    _assert_same_bits(a, b)
    np.testing.assert_array_equal(a.ys["X"], saved_x)
    other = run(sc.params.replace(sampling=sc.params.sampling.replace(key=jax.random.PRNGKey(1))))
    quiet = sc.params.sampling.replace(**{k: jnp.zeros(()) for k in STDS})
    clean = run(sc.params.replace(sampling=quiet))
    for c in (other, clean):
        d = np.abs(np.asarray(c.ys["q"][1:]) - np.asarray(a.ys["q"][1:])).max()
        assert 1e-6 < d < 1e-2, d


def test_gradient_through_a_noisy_rollout_matches_central_differences():
    """10 samples of the noisy, delayed, lossy example with the smooth sign
    (fixed key; one plant sub-step, a save per sample: the smallest program):
    d/d(k4, alpha, gamma1, noise_X std) of a tracking cost."""
    sc = mrmjax.load_scenario(EXAMPLE, overrides={"observer": {"sign_eps": 0.05},
                                                  "implementation": {"quantization_q": 0.0, "substeps": 1}})
    p0 = sc.params

    def cost(theta):
        g = p0.gains.replace(k4=theta[0], alpha=theta[1], gamma1=theta[2])
        p = p0.replace(gains=g, sampling=p0.sampling.replace(noise_X=theta[3]))
        sol = mrmjax.rollout(p, sc.state0, 0.01, save_every=1e-3)
        lead = sol.ys["X0"][:, None]
        return jnp.sum((sol.ys["X"] - lead) ** 2) + 1e-3 * jnp.sum(sol.final.ahat_d ** 2)

    vg = jax.jit(jax.value_and_grad(cost))
    theta = jnp.asarray([5.0, 20.0, 3.0, 0.02])
    _, grad = vg(theta)
    grad = np.asarray(grad)
    assert np.all(np.isfinite(grad)) and np.all(np.abs(grad) > 0)
    for i in range(4):
        h = 1e-5 * float(theta[i])
        e = jnp.zeros(4).at[i].set(h)
        fd = (float(vg(theta + e)[0]) - float(vg(theta - e)[0])) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5, err_msg=f"component {i}")


# -- validation -------------------------------------------------------------------------------
@pytest.mark.parametrize("imp, match", [
    ({"control_period": -1e-3}, r"control_period = -0.001 must be .* > 0"),
    ({"control_period": 3e-3}, r"horizon = 20.0 must be a whole multiple of implementation.control_period"),
    ({"control_period": 1e-3, "delay": 1.5}, r"implementation.delay counts whole samples"),
    ({"control_period": 1e-3, "delay": [[0, 1], [1, 0]]}, r"implementation.delay must be a number or an N×N matrix \(4×4"),
    ({"control_period": 1e-3, "loss": 1.2}, r"implementation.loss is a probability in \[0, 1\]"),
    ({"control_period": 1e-3, "noise_q": -1.0}, r"implementation.noise_q = -1.0 must be a number ≥ 0"),
    ({"control_period": 1e-3, "substeps": 0}, r"implementation.substeps = 0 must be an integer ≥ 1"),
    ({"control_period": 1e-3, "filter_update": "rk4"}, r"implementation.filter_update = 'rk4'"),
    ({"control_period": 1e-3, "filter_update": "exact"}, r"'exact' applies to controller c43"),
    ({"control_period": 1e-3, "noise_dX": 0.1}, None),
    ({"noise_q": 0.1}, r"implementation.noise_q applies to a sampled controller: give implementation.control_period"),
    ({"control_period": 1e-3, "jitter": 0.1}, r"unknown key 'implementation.jitter'"),
    ({"control_period": 1e-3, "leader_delay": [1, 2]}, r"implementation.leader_delay = \[1, 2\] must be a whole number"),
])
def test_bad_settings_rejected(imp, match):
    if match is None:  # valid for (29), which reads Ẋ; (43) does not
        mrmjax.load_scenario("sim2", overrides={"implementation": imp})
        with pytest.raises(ScenarioError, match=r"implementation.noise_dX: controller c43 does not read Ẋ"):
            mrmjax.load_scenario("sim3", overrides={"implementation": imp})
        return
    with pytest.raises(ScenarioError, match=match):
        mrmjax.load_scenario("sim2", overrides={"implementation": imp})


def test_grid_and_observer_sensor_checks():
    with pytest.raises(ScenarioError, match=r"save_every = 0.0015 must be a whole multiple"):
        mrmjax.load_scenario("sim2", overrides={"save_every": 1.5e-3, "horizon": 0.03,
                                                "implementation": {"control_period": 1e-3}})
    with pytest.raises(ScenarioError, match=r"whole number of the 4 sub-steps"):
        mrmjax.load_scenario("sim2", overrides={"save_every": 1e-3 / 3, "horizon": 0.003,
                                                "implementation": {"control_period": 1e-3}})
    with pytest.raises(SamplingError, match=r"the observer alone reads no sensor"):
        sampling(4, "observer", 1e-3, noise_X=0.1)
    from mrmjax.tune import TuneError, load_config

    with pytest.raises(TuneError, match=r"evaluation.horizon = 20.0005 with the scenario's implementation"):
        load_config({"scenario": EXAMPLE, "tune": ["k4"], "horizon": 0.02, "evaluation": {"horizon": 20.0005}})
    sc = mrmjax.load_scenario("sim2", overrides={"implementation": {"control_period": 1e-3, "delay": DELAY}})
    assert sc.params.sampling.buffer == 4 and sc.params.sampling.delay.dtype == jnp.int32
    wrong = sc.params.replace(sampling=sampling(3, "c29", 1e-3, delay=1))
    with pytest.raises(SamplingError, match=r"Params.sampling.delay has shape \(3, 3\) for a team of 4"):
        mrmjax.rollout(wrong, sc.state0, 0.01, save_every=1e-3)
    assert mrmjax.load_scenario("sim2").params.sampling is None


def test_drawn_delays_and_losses():
    """``[low, high]``: one value per edge, drawn once from the seed: within
    the bounds, every whole delay of the range drawn, the same for the same
    seed, another for another; zero on the diagonal."""
    n = 6
    a = sampling(n, "c29", 1e-3, delay=[1, 3], loss=[0.02, 0.1], seed=4)
    b = sampling(n, "c29", 1e-3, delay=[1, 3], loss=[0.02, 0.1], seed=4)
    c = sampling(n, "c29", 1e-3, delay=[1, 3], loss=[0.02, 0.1], seed=5)
    d, p = np.asarray(a.delay), np.asarray(a.loss)
    off = ~np.eye(n, dtype=bool)
    assert set(d[off].tolist()) == {1, 2, 3} and np.all(np.diag(d) == 0) and a.buffer == 4
    assert np.all((p[off] >= 0.02) & (p[off] <= 0.1)) and len(set(p[off].tolist())) == n * (n - 1)
    np.testing.assert_array_equal(a.delay, b.delay)
    np.testing.assert_array_equal(a.loss, b.loss)
    assert not np.array_equal(a.delay, c.delay) and not np.array_equal(a.loss, c.loss)
    with pytest.raises(SamplingError, match=r"implementation.delay = \[3, 1\]: \[low, high\]"):
        sampling(n, "c29", 1e-3, delay=[3, 1])
    with pytest.raises(SamplingError, match=r"implementation.loss = \[0.2, 1.5\]"):
        sampling(n, "c29", 1e-3, loss=[0.2, 1.5])
