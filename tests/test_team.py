"""Mixed teams (spec section 9): agents with different robot models that
share the task dimension, each model's agents one vmapped group.

The same planar arm is written two ways: as tests/data/planar2r.urdf and as a
modified-DH table whose frames are the URDF's (inertias rotated into the link
frames here), adapting the full inertial parameters, so both have the same
``π`` but different kinematic parameters (5 URDF translations, 3 DH ones)."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.laws.measured import measured_velocity_law
from mrmjax import consensus_error

DATA = pathlib.Path(__file__).parent / "data"
GRAVITY = [0.0, -9.81, 0.0]


def _rpy(r, p, y):
    cx, sx, cy, sy, cz, sz = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _inertia(ixx, ixy, ixz, iyy, iyz, izz, rpy):
    i = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    r = _rpy(*rpy)
    return (r @ i @ r.T).tolist()


#: planar2r.urdf's chain as a modified-DH table (frame i on joint i, as the URDF's link frames).
DH_TABLE = [
    dict(d=0.1, mass=1.3, com=[0.47, 0.031, 0.012], inertia=_inertia(0.0021, 0.0003, -0.0002, 0.112, 0.0004, 0.113,
                                                                   (0.05, -0.1, 0.2))),
    dict(a=0.9, mass=0.8, com=[0.55, -0.024, 0.007], inertia=_inertia(0.0011, -0.0002, 0.0001, 0.0835, -0.0003, 0.084,
                                                                    (-0.1, 0.05, 0.1))),
]
URDF = dict(model="urdf", file=str(DATA / "planar2r.urdf"), base_link="base", tip_link="hand", tool=[0.1, 0.02, 0.0],
            gravity=GRAVITY, parameters="full")
DH = dict(model="dh", convention="modified", table=DH_TABLE, tool=[1.2, 0.07, 0.0], gravity=GRAVITY, parameters="full")
Q0 = [[0.3, 1.2], [-0.4, 1.6], [0.9, -1.1], [0.2, 0.8]]


def _base(robot: dict, **initial) -> dict:
    """sim2's graph and gains, a smaller circle, this robot table, no estimates unless given."""
    cfg = mrmjax.read_config("sim2")
    cfg["leader"] |= {"center": [1.2, 0.6], "radius": 0.3}
    cfg["initial"] = {"q": Q0, "qd": [[0.1, -0.2], [0.0, 0.3], [-0.2, 0.1], [0.2, 0.0]], "vhat": [[0.1, 0.0]] * 4}
    cfg["initial"] |= initial
    cfg["robot"] = robot
    return cfg


def _group(model, agents, scale_k=1.0):
    arm = mrmjax.robots.from_dh(DH_TABLE, convention="modified", tool=tuple(DH["tool"]), gravity=tuple(GRAVITY),
                                parameters="full") if model is DH else mrmjax.robots.from_urdf(
        URDF["file"], "base", "hand", tool=tuple(URDF["tool"]), gravity=tuple(GRAVITY), parameters="full")
    ak, ad = arm.nominal_params()
    return dict(model, agents=agents, ahat_k=(scale_k * np.asarray(ak)).tolist(), ahat_d=(0.7 * np.asarray(ad)).tolist())


@pytest.fixture(scope="module")
def teams():
    """``(mixed, homogeneous)``: URDF agents 1, 3 and DH agents 2, 4; four DH agents."""
    mixed = mrmjax.load_scenario(_base({"group": [_group(URDF, [1, 3]), _group(DH, [2, 4])]}))
    dh = _group(DH, [1])
    homog = mrmjax.load_scenario(_base(dict(DH), ahat_k=dh["ahat_k"], ahat_d=dh["ahat_d"]))
    return mixed, homog


@pytest.fixture(scope="module")
def field():
    return jax.jit(lambda p, s, t: mrmjax.evaluate(p, s, t))


def test_the_same_arm_two_ways_equals_the_homogeneous_team(teams, field):
    """A team of planar2r (URDF) and its DH table follows the four-DH team over
    0.05 s (RK4 at 2.5 ms on the compiled field) to round-off, in the joints
    (so in X: the same arm) and the estimates: the same π, the
    true kinematics as estimates (their coordinates differ, so Γ2 sees the
    same zero), adaptation of π from 0.7 π."""
    mixed, homog = teams
    assert isinstance(mixed.params.robot, mrmjax.robots.MixedTeam) and mixed.params.a_k.shape == (4, 5)
    assert homog.params.a_k.shape == (4, 3)
    np.testing.assert_allclose(mixed.params.a_d, homog.params.a_d, rtol=1e-12)
    ym, yh = mixed.state0, homog.state0
    for k in range(20):
        t = jnp.asarray(k * 2.5e-3)
        ym = mrmjax.rk4_step(lambda y, t_: field(mixed.params, y, t_), ym, t, 2.5e-3)[0]
        yh = mrmjax.rk4_step(lambda y, t_: field(homog.params, y, t_), yh, t, 2.5e-3)[0]
    assert np.max(np.abs(ym.q - yh.q)) < 1e-11 and np.max(np.abs(ym.q - homog.state0.q)) > 1e-3  # it moved
    np.testing.assert_allclose(ym.qd, yh.qd, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ym.vhat, yh.vhat, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ym.ahat_d, yh.ahat_d, rtol=0, atol=1e-10)
    urdf_k = mixed.params.a_k[np.array([0, 2])]
    np.testing.assert_allclose(ym.ahat_k[np.array([0, 2])], urdf_k, atol=1e-10)  # true estimates stay
    assert np.all(ym.ahat_k[np.array([1, 3]), 3:] == 0)  # the DH agents' padding never moves


def test_each_agent_follows_its_own_models_law(teams, field):
    """At a state with every estimate off, each agent's τ, dâ_k/dt, dâ_d/dt in
    the mixed team are its model's law (29)-(30) on that agent alone, with the
    neighbour signals (consensus errors of X, Ẋ, the observer's dv̂/dt) formed
    here from each agent's own forward kinematics."""
    mixed, _ = teams
    p = mixed.params
    team = p.robot
    rng = np.random.default_rng(3)
    s = mixed.state0
    s = s.replace(ahat_k=s.ahat_k * (1 + 0.1 * rng.normal(size=s.ahat_k.shape)),
                  ahat_d=s.ahat_d + 0.05 * rng.normal(size=s.ahat_d.shape), q=s.q + 0.2 * rng.normal(size=s.q.shape))
    s = s.replace(ahat_k=jnp.where(p.a_k == 0, 0.0, s.ahat_k))  # padding entries stay zero
    t = jnp.asarray(0.7)
    d, aux = field(p, s, t)
    lead = p.leader.derivatives(t, 1)
    kin = {m: jax.jit(lambda q, qd, ak, m=m: (m.forward_kinematics(q, ak), m.jacobian(q, ak) @ qd)) for m in team.models}
    x, xd = [], []
    for i in range(4):
        m = team.model_of(i)
        xi, xdi = kin[m](s.q[i], s.qd[i], p.a_k[i, :m.n_k])
        x.append(xi + p.base[i])
        xd.append(xdi)
    x, xd = jnp.stack(x), jnp.stack(xd)
    e, de = consensus_error(p.graph, x, lead[0]), consensus_error(p.graph, xd, lead[1])
    laws = {}
    for i in range(4):
        m = team.model_of(i)
        if m not in laws:
            laws[m] = jax.jit(lambda *a, m=m: measured_velocity_law(m, p.gains, p.w0, p.mu0, *a))
        tau, dak, dad, _ = laws[m](s.q[i], s.qd[i], s.vhat[i], d.vhat[i], s.ahat_k[i, :m.n_k], s.ahat_d[i, :m.n_d],
                                   e[i], de[i], xd[i])
        np.testing.assert_allclose(aux.tau[i], tau, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(d.ahat_k[i, :m.n_k], dak, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.ahat_d[i, :m.n_d], dad, rtol=1e-10, atol=1e-12)
        assert np.all(d.ahat_k[i, m.n_k:] == 0) and np.all(d.ahat_d[i, m.n_d:] == 0)
    assert len(laws) == 2 and np.max(np.abs(aux.tau[0] - aux.tau[1])) > 1e-3


def test_bad_groups_are_named():
    """Overlapping and missing agents, different task dimensions, keys in the
    wrong place: clear errors before anything compiles."""
    g = lambda agents, **kw: dict(model="planar2", agents=agents, ahat_k=[1.0, 1.0], ahat_d=[1.0, 0.5, 0.5]) | kw
    arm3 = dict(model="urdf", file=str(DATA / "arm3.urdf"), base_link="world_base", tip_link="tool_link",
                parameters="full", agents=[3, 4], ahat_k=[0.0] * 20, ahat_d=[0.0] * 40)
    cases = [([g([1, 2]), g([2, 3, 4])], "agent 2 is in robot.group\\[1\\] and in robot.group\\[2\\]"),
             ([g([1, 2]), g([4])], "agents \\[3\\] are in no robot.group"),
             ([g([1, 2]), g([3, 7])], "robot.group\\[2\\].agents names agent 7"),
             ([g([1, 2]), arm3], "must share the task dimension"),
             ([g([1, 2]), g([3, 4], ahat_d=[1.0])], "robot.group\\[2\\].ahat_d"),
             ([g([1, 2]), {k: v for k, v in g([3, 4]).items() if k != "ahat_k"}], "robot.group\\[2\\].ahat_k is missing"),
             ([g([1, 2]), g([3, 4], colour=1)], "robot.group\\[2\\].colour")]
    for groups, match in cases:
        with pytest.raises(mrmjax.ScenarioError, match=match):
            mrmjax.load_scenario(_base({"group": groups}))
    with pytest.raises(mrmjax.ScenarioError, match="initial.ahat_k"):
        mrmjax.load_scenario(_base({"group": [g([1, 2]), g([3, 4])]}, ahat_k=[1.0, 1.0]))
    with pytest.raises(mrmjax.ScenarioError, match="robot.l1: with \\[\\[robot.group\\]\\]"):
        mrmjax.load_scenario(_base({"group": [g([1, 2]), g([3, 4])], "l1": 1.0}))
    with pytest.raises(mrmjax.ScenarioError, match="robot.group.1..model is missing"):
        mrmjax.load_scenario(_base({"group": [{"agents": [1, 2]}, g([3, 4])]}))


def test_a_batch_of_mixed_teams_equals_each_team_alone(teams, field):
    """The generic pipeline's batch field (component-major, every leaf (…, N, B):
    mrmjax.network._minor) on three mixed teams, each with its own gains and graph and
    its own time, the first with a NaN joint angle: each member's rates and torques are
    those of the team alone (the module's field), and the NaN stays in its
    member (the models' kept sines, mrmjax._scalar.sincos, must not
    spread it); the observer's switching functions too. The reference runs the
    same pipeline on one team (the per-agent laws alone:
    test_each_agent_follows_its_own_models_law)."""
    from mrmjax.network._system import MinorField

    mixed, _ = teams
    p0, s0 = mixed.params, mixed.state0
    ring = mrmjax.Graph(jnp.asarray(mrmjax.ring(4)), jnp.asarray([0.0, 1.0, 0.0, 1.0]))
    ps = [p0, p0.replace(gains=p0.gains.replace(k4=7.0, alpha=31.0, gamma1=2.5)), p0.replace(graph=ring)]
    rng = np.random.default_rng(5)
    ss = [s0.replace(q=s0.q + 0.1 * k * rng.normal(size=s0.q.shape), qd=s0.qd + 0.2 * rng.normal(size=s0.q.shape))
          for k in range(3)]
    ss[0] = ss[0].replace(q=ss[0].q.at[0, 0].set(jnp.nan))  # the first entry of the batch's q (2, N, B)
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)
    f = MinorField(stack(ps), batch=True, batch_params=True)
    ts = jnp.asarray([0.4, 0.9, 1.3])  # one time per member, as a located step's split times are
    y = f.to_y(stack(ss))
    dy, aux, sw = jax.jit(lambda y_: (lambda d_, a_: (d_, a_, f.switching(y_, d_, ts)))(*f.rates(y_, ts)))(y)
    assert set(dy.fields) == {"q", "qd", "vhat", "xi", "ahat_d", "ahat_k"}  # (29)'s state: no (43) filters
    d = f.to_state(dy, stack(ss))
    for k in range(3):
        ref, ref_aux = field(ps[k], ss[k], ts[k])
        ref_sw = jax.jit(mrmjax.network._system.switching)(ps[k], ss[k], ref, ts[k])
        for a, b in zip(sw, ref_sw):  # the observer's switching functions, (n_x, N, B) against (N, n_x)
            np.testing.assert_allclose(np.moveaxis(np.asarray(a)[..., k], 0, -1), b, rtol=1e-11, atol=1e-11)
        if k > 0:
            assert np.all(np.isfinite(np.asarray(aux.tau[:, k])))
        for name in ("q", "qd", "vhat", "xi", "ahat_d", "ahat_k"):
            np.testing.assert_allclose(getattr(d, name)[k], getattr(ref, name), rtol=1e-11, atol=1e-11, err_msg=name)
        np.testing.assert_allclose(aux.tau[:, k], ref_aux.tau, rtol=1e-11, atol=1e-11)
    assert np.isnan(np.asarray(aux.tau[0, 0])).any()
