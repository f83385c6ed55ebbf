"""Arms at known base poses (spec section 9 with the known rotation applied):
``X_i = R_i h(q_i) + p_i``, ``J_i = R_i ∂h/∂q``, ``Y_k`` rotated alike, the
dynamics the arm's own (:class:`mrmjax.robots.Placed`, ``Params.base_rotation``).

The oracle for the network is the team itself seen from each arm's frame:
agent ``i``'s rates, torque and task point in the world team equal, rotated
back, those of the same team written in its own frame (agent ``i`` at the
identity, agent ``j`` at ``R_iᵀ R_j`` and ``R_iᵀ (p_j − p_i)``, the leader at
``R_iᵀ (X0 − p_i)``). The observer (8)'s ``sgn`` acts per component, so the
laws are covariant only under signed permutations: the yaws are quarter
turns. A general rotation (roll, pitch, yaw) of the kinematics is checked
against the same URDF with its base turned by a fixed joint."""

import dataclasses
import pathlib
import re
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax import robots
from mrmjax import RK4

DATA = pathlib.Path(__file__).parent / "data"
QUARTERS = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi
BASES2 = np.array([[0.3, -0.2], [-0.4, 0.1], [0.2, 0.5], [-0.1, -0.3]])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Framed:
    """``leader`` seen from a frame at ``rot``, ``offset``: ``Rᵀ (X0 − p)`` and ``Rᵀ`` of its derivatives."""

    leader: Any
    rot: jax.Array
    offset: jax.Array

    def derivatives(self, t, order: int = 1):
        d = self.leader.derivatives(t, order)
        p = jnp.reshape(self.offset, self.offset.shape + (1,) * jnp.ndim(t))
        d = d.at[0].add(-p)
        return jnp.einsum("ji,kj...->ki...", self.rot, d)


def quarter_turns(n_x: int) -> np.ndarray:
    """The yaws as exact signed permutations (``cos(π/2)`` rounded to 0)."""
    return np.round(robots.yaw_matrix(QUARTERS, n_x))


def in_frame(params, state, i: int):
    """The team ``params, state`` written in agent ``i``'s base frame."""
    r, p = np.asarray(params.base_rotation), np.asarray(params.base)
    ri = r[i]
    back = lambda v: jnp.asarray(np.asarray(v) @ ri)  # rows R_iᵀ v
    task = {k: back(v) for k, v in state.fields.items() if k in ("vhat", "xi")}
    inner = params.leader.leader
    return (params.replace(base_rotation=jnp.asarray(np.einsum("ji,njk->nik", ri, r)),
                           base=jnp.asarray((p - p[i]) @ ri),
                           leader=Framed(inner, jnp.asarray(ri), jnp.asarray(p[i]))),
            state.replace(**task))


def world(params, rotation, base):
    eye = jnp.eye(rotation.shape[-1])
    return params.replace(base_rotation=jnp.asarray(rotation), base=jnp.asarray(base),
                          leader=Framed(params.leader, eye, jnp.zeros(rotation.shape[-1])))


@pytest.fixture(scope="module")
def planar_team():
    """sim2's team at quarter-turn yaws, each base placed so that its tool point at
    :func:`_state`'s ``q`` is where it is unturned, off by ``BASES2 / 10`` (a start the
    paper's gains hold)."""
    sc = mrmjax.load_scenario("sim2")
    r = quarter_turns(2)
    h, _ = mrmjax.measure(sc.params, _state(sc, 2))
    base = np.asarray(h) - np.einsum("nij,nj->ni", r, np.asarray(h)) + BASES2 / 10
    return sc, world(sc.params, r, base)


def _state(sc, seed):
    rng = np.random.default_rng(seed)
    s = sc.state0
    n, d = s.vhat.shape
    return s.replace(q=s.q + 0.2 * rng.standard_normal(s.q.shape), qd=rng.standard_normal(s.qd.shape),
                     vhat=rng.standard_normal((n, d)), xi=0.3 * rng.standard_normal((n, d)))


def test_rotated_team_equals_each_arm_in_its_own_frame(planar_team):
    """Rates, torque and the measurement of every agent at a random state."""
    sc, params = planar_team
    state = _state(sc, 1)
    t = jnp.asarray(0.7)
    evaluate, measure = jax.jit(mrmjax.evaluate), jax.jit(mrmjax.measure)  # one compilation for the five teams
    d, aux = evaluate(params, state, t)
    x, xd = measure(params, state)
    r, p = np.asarray(params.base_rotation), np.asarray(params.base)
    for i in range(4):
        pi, si = in_frame(params, state, i)
        di, auxi = evaluate(pi, si, t)
        xi, xdi = measure(pi, si)
        np.testing.assert_allclose(x[i], r[i] @ xi[i] + p[i], rtol=0, atol=1e-14)
        np.testing.assert_allclose(xd[i], r[i] @ xdi[i], rtol=0, atol=1e-13)
        np.testing.assert_allclose(aux.tau[i], auxi.tau[i], rtol=1e-11, atol=1e-11)
        for k, v in d.fields.items():
            vi = np.asarray(di.fields[k][i])
            want = r[i] @ vi if k in ("vhat", "xi") else vi
            np.testing.assert_allclose(v[i], want, rtol=1e-11, atol=1e-11, err_msg=f"d{k}, agent {i + 1}")
    # the rotation is felt: the same state without it gives other rates
    d0, aux0 = mrmjax.evaluate(params.replace(base_rotation=None), state, t)
    assert np.max(np.abs(aux0.tau - aux.tau)) > 1e-3


def test_rotated_rollout_equals_each_arm_in_its_own_frame(planar_team):
    """A short fixed-step rollout: every agent's q, τ and X, rotated back (one compilation for the five teams)."""
    sc, params = planar_team
    run = lambda p, s: mrmjax.simulate(p, s, 0.02, save_every=0.01, integrator=RK4(dt=2.5e-5)).ys  # spec section 7
    state = _state(sc, 2)  # away from sim2's singular start (spec section 7)
    ys = run(params, state)
    r, p = np.asarray(params.base_rotation), np.asarray(params.base)
    assert np.all(np.isfinite(ys["X"]))
    for i in range(4):
        yi = run(*in_frame(params, state, i))
        np.testing.assert_allclose(ys["q"][:, i], yi["q"][:, i], rtol=0, atol=1e-10)
        np.testing.assert_allclose(ys["tau"][:, i], yi["tau"][:, i], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ys["X"][:, i], yi["X"][:, i] @ r[i].T + p[i], rtol=0, atol=1e-10)


def _turned_urdf(tmp_path, rpy) -> pathlib.Path:
    """arm3.urdf on a new root link, its old root turned by ``rpy`` (a fixed joint at the origin)."""
    text = (DATA / "arm3.urdf").read_text()
    root = ('<link name="turned"/><joint name="turn" type="fixed"><parent link="turned"/><child link="world_base"/>'
            f'<origin xyz="0 0 0" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/></joint>')
    path = tmp_path / "arm3_turned.urdf"
    path.write_text(re.sub(r'(<link name="world_base"/>)', r"\1" + root, text, count=1))
    return path


def test_placed_kinematics_equal_a_turned_urdf(tmp_path):
    """``R h``, ``R J``, ``R Y_k`` of a general rotation (roll, pitch, yaw), against the URDF reader
    on the same arm whose base a fixed joint turns: the same ``a_k``, another chain."""
    rpy = (0.4, -0.7, 2.1)
    kw = dict(tool=(0.05, -0.02, 0.03), gravity=(0, 0, 0), parameters="full")  # no base-set analysis: 3 s less
    arm = robots.from_urdf(DATA / "arm3.urdf", "world_base", "tool_link", **kw)
    turned = robots.from_urdf(_turned_urdf(tmp_path, rpy), "turned", "tool_link", **kw)
    assert turned.k_names == arm.k_names
    a_k = np.asarray(arm.nominal_params()[0]) * (1 + 0.1 * np.arange(arm.n_k))  # other values than the file's
    view = robots.Placed(arm, jnp.asarray(robots.rpy_matrix(rpy)))
    rng = np.random.default_rng(3)
    q, qd = rng.uniform(-2, 2, (4, 3)), rng.standard_normal((4, 3))
    names = ("X", "J", "Y_k", "points")
    kinematics = lambda m, q_, qd_: (m.forward_kinematics(q_, a_k), m.jacobian(q_, a_k), m.kinematic_regressor(q_, qd_),
                                     m.joint_positions(q_, a_k))
    got = jax.jit(jax.vmap(lambda a, b: kinematics(view, a, b)))(q, qd)
    want = jax.jit(jax.vmap(lambda a, b: kinematics(turned, a, b)))(q, qd)
    for name, g, w in zip(names, got, want):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-14, err_msg=name)
    # the world-frame measurement through the team's parameters: X = R h + p
    sc_like = mrmjax.Params(graph=None, gains=None, leader=None, a_k=jnp.asarray(a_k)[None], a_d=jnp.zeros((1, 1)),
                            base=jnp.asarray([[0.1, 0.2, -0.3]]), w0=None, mu0=None, robot=arm,
                            base_rotation=jnp.asarray(robots.rpy_matrix(rpy))[None])
    x, xd = mrmjax.measure(sc_like, mrmjax.State(q=jnp.asarray(q[:1]), qd=jnp.asarray(qd[:1])))
    np.testing.assert_allclose(x[0], turned.forward_kinematics(q[0], a_k) + np.array([0.1, 0.2, -0.3]), atol=1e-14)
    np.testing.assert_allclose(xd[0], turned.jacobian(q[0], a_k) @ qd[0], atol=1e-14)


def _sim2(**robot) -> dict:
    cfg = mrmjax.read_config("sim2")
    cfg["robot"] |= robot
    return cfg


def test_scenario_yaw_and_rpy_give_the_rotations():
    sc = mrmjax.load_scenario(_sim2(base_yaw=[0.1, 0.2, 0.3, 0.4]))
    np.testing.assert_allclose(sc.params.base_rotation, robots.yaw_matrix([0.1, 0.2, 0.3, 0.4], 2), atol=0)
    assert mrmjax.load_scenario("sim2").params.base_rotation is None
    np.testing.assert_allclose(robots.rpy_matrix([0.0, 0.0, 0.3]), robots.yaw_matrix(0.3, 3), atol=1e-16)
    r = robots.rpy_matrix([0.3, -0.2, 0.5])  # URDF's fixed-axis order: R_z R_y R_x
    rx = np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    ry = np.array([[np.cos(-0.2), 0, np.sin(-0.2)], [0, 1, 0], [-np.sin(-0.2), 0, np.cos(-0.2)]])
    np.testing.assert_allclose(r, robots.yaw_matrix(0.5, 3) @ ry @ rx, atol=1e-15)


SPATIAL_ROBOT = {"model": "dh", "convention": "standard", "gravity": True, "tool": [0.0, 0.0, 0.3], "parameters": "full",
                 "table": [{"a": 0.0, "alpha": 1.5707963267948966, "mass": 1.0, "com": [0, 0, 0],
                            "inertia": [0.1, 0, 0, 0.1, 0, 0.1]},
                           {"a": 0.4, "mass": 2.0, "com": [-0.2, 0, 0], "inertia": [0.01, 0, 0, 0.05, 0, 0.05]},
                           {"a": 0.0, "alpha": -1.5707963267948966, "d": 0.1, "mass": 1.0, "com": [0, 0, 0.1],
                            "inertia": [0.02, 0, 0, 0.02, 0, 0.01]}]}


@pytest.mark.parametrize("robot, match", [
    (dict(base_rpy=[0.0, 0.1]), r"'robot.base_rpy' must have shape \(4, 3\) \(or \(3,\), shared by every agent\), got shape \(2,\)"),
    (dict(base_rpy=[[0.0, 0.0, 0.1]] * 3), r"'robot.base_rpy' must have shape \(4, 3\).*got shape \(3, 3\)"),
    (dict(base_rpy="yaw"), r"robot.base_rpy"),
    (dict(base_yaw=[0.1, 0.2]), r"'robot.base_yaw' must have shape \(4,\) \(or \(\), shared by every agent\)"),
    (dict(base_yaw=[0.1, 0.2, float("nan"), 0.0]), r"'robot.base_yaw' = .* is not finite"),
    (dict(base_rpy=[0.0, 0.0, 0.1], base_yaw=0.1), r"give the orientation once"),
])
def test_bad_base_orientation_is_refused(robot, match):
    cfg = _sim2()
    cfg["robot"] = {"model": "dh", **SPATIAL_ROBOT, **robot}
    cfg["leader"] = {"kind": "circle", "center": [0.3, 0.0, 0.2], "radius": 0.05, "normal": [0.0, 0.0, 1.0]}
    cfg["initial"] = {"q": [[0.1, 0.2, 0.3]] * 4, "vhat": [[0.0] * 3] * 4}
    with pytest.raises(mrmjax.ScenarioError, match=match):
        mrmjax.load_scenario(cfg)


def test_a_tilt_with_gravity_is_refused():
    cfg = _sim2()
    cfg["robot"] = {**SPATIAL_ROBOT, "base_rpy": [[0.0, 0.0, 0.5], [0.2, 0.0, 0.0], [0.0] * 3, [0.0] * 3]}
    cfg["leader"] = {"kind": "circle", "center": [0.3, 0.0, 0.2], "radius": 0.05, "normal": [0.0, 0.0, 1.0]}
    cfg["initial"] = {"q": [[0.1, 0.2, 0.3]] * 4, "vhat": [[0.0] * 3] * 4}
    with pytest.raises(mrmjax.ScenarioError, match=r"agent 2's base rotation tilts gravity.*turn gravity off"):
        mrmjax.load_scenario(cfg)


def test_planar_tasks_turn_by_a_yaw_only():
    with pytest.raises(mrmjax.ScenarioError, match=r"robot.base_rpy applies to a 3-D task.*give robot.base_yaw"):
        mrmjax.load_scenario(_sim2(base_rpy=[0.0, 0.0, 0.1]))
    # the paper's arm with gravity has it in its plane (along −y): a yaw would tilt it
    with pytest.raises(mrmjax.ScenarioError, match=r"agent 1's base rotation tilts gravity"):
        mrmjax.load_scenario(_sim2(base_yaw=0.3, gravity=True))
    with pytest.raises(robots.PoseError, match=r"not a rotation"):
        robots.check_rotation(robots.PlanarTwoLink(), np.array([[[1.0, 0.0], [0.0, -1.0]]]))


def test_a_mixed_team_splits_the_rotations_with_its_groups():
    """Each group's model sees its own agents' rotations (non-contiguous groups: taken and put back)."""
    from mrmjax.network._minor import Layout
    from mrmjax.network._system import _per

    team = robots.MixedTeam((robots.PlanarTwoLink(), robots.PlanarTwoLink(gravity=True)), ((0, 2), (1, 3)))
    yaw = np.array([0.1, 0.2, 0.3, 0.4])
    rot = jnp.asarray(np.moveaxis(robots.yaw_matrix(yaw, 2), 0, -1))  # component-major (2, 2, N)
    got = _per(Layout(), team, lambda m, x: (m.rotation[1, 0] + 0 * x, jnp.full_like(x, float(m.model.robot.gravity))), jnp.zeros(4),
               rotation=rot)
    np.testing.assert_allclose(got[0], np.sin(yaw), atol=1e-16)
    np.testing.assert_allclose(got[1], [0, 1, 0, 1])  # which group ran each agent
