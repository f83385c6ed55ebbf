"""The general serial arm (spec section 9): against hand derivations (the
paper's arm, an independent Lagrangian), Pinocchio and MuJoCo, Properties 1-2,
base parameters, and every description it rejects."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.robots import ModelError, from_dh, from_urdf
from mrmjax.robots.planar2 import PlanarTwoLink

DATA = pathlib.Path(__file__).parent / "data"
# The paper's arm with every value distinct, so that a swap shows.
L1, L2, M1, M2, LG1, LG2, G = 1.0, 1.2, 1.3, 0.7, 0.45, 0.65, 9.81
BODY = dict(l1=L1, l2=L2, m1=M1, m2=M2, lg1=LG1, lg2=LG2)
rng = np.random.default_rng(7)


def paper_dh(convention, gravity, **kw):
    if convention == "standard":  # frame i at the end of link i
        table = [dict(a=L1, mass=M1, com=[LG1 - L1, 0, 0]), dict(a=L2, mass=M2, com=[LG2 - L2, 0, 0])]
        tool = (0.0, 0.0, 0.0)
    else:  # frame i on joint i
        table = [dict(mass=M1, com=[LG1, 0, 0]), dict(a=L1, mass=M2, com=[LG2, 0, 0])]
        tool = (L2, 0.0, 0.0)
    return from_dh(table, convention=convention, tool=tool, gravity=(0.0, -G, 0.0) if gravity else (0, 0, 0), **kw)


def rand(n, k=1, batch=4):
    return [jnp.asarray(rng.normal(size=(batch, n))) for _ in range(k)]


#: Every model quantity a test compares, from the arm's own methods (``Mdot`` by jax.jacfwd).
QUANTITIES = {
    "M": lambda arm, q, qd, qdr, qddr, ak, ad: arm.inertia(q, ad),
    "C": lambda arm, q, qd, qdr, qddr, ak, ad: arm.coriolis(q, qd, ad),
    "Cs": lambda arm, q, qd, qdr, qddr, ak, ad: arm.christoffel(q, qd, ad),
    "G": lambda arm, q, qd, qdr, qddr, ak, ad: arm.gravity_torque(q, ad),
    "Mdot": lambda arm, q, qd, qdr, qddr, ak, ad: jax.jacfwd(arm.inertia)(q, ad) @ qd,
    "Y": lambda arm, q, qd, qdr, qddr, ak, ad: arm.dynamic_regressor(q, qd, qdr, qddr),
    "Ypi": lambda arm, q, qd, qdr, qddr, ak, ad: arm.full_regressor(q, qd, qdr, qddr),
    "X": lambda arm, q, qd, qdr, qddr, ak, ad: arm.forward_kinematics(q, ak),
    "J": lambda arm, q, qd, qdr, qddr, ak, ad: arm.jacobian(q, ak),
    "Yk": lambda arm, q, qd, qdr, qddr, ak, ad: arm.kinematic_regressor(q, qd),
    "p": lambda arm, q, qd, qdr, qddr, ak, ad: arm.tool_position(q, ak),
}


def evaluate(arm, q, qd, qdr, qddr, a_k=None, a_d=None, keys=tuple(QUANTITIES)):
    """The model quantities ``keys`` at a batch of arguments, evaluated eagerly
    (op by op, under ``vmap``): a serial arm's model is thousands of scalar
    operations, which XLA takes 20-35 s of CPU to compile for a 3-DOF arm and
    eager dispatch runs in 1-7 s, each primitive's kernel compiled once for the
    whole module (docs/testing.md)."""
    ak0, ad0 = arm.nominal_params()
    ak, ad = ak0 if a_k is None else a_k, ad0 if a_d is None else a_d
    return {k: np.asarray(jax.vmap(lambda *x: QUANTITIES[k](arm, *x, ak, ad))(q, qd, qdr, qddr)) for k in keys}


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def arm3():
    return from_urdf(DATA / "arm3.urdf", "world_base", "tool_link", tool=(0.05, -0.02, 0.03))


@pytest.fixture(scope="module")
def planar2r():
    return from_urdf(DATA / "planar2r.urdf", "base", "hand", tool=(0.1, 0.02, 0.0), gravity=(0.0, -9.81, 0.0))


# -- the paper's arm ------------------------------------------------------------------------
@pytest.mark.parametrize("convention,gravity", [("standard", False), ("modified", True)])
def test_paper_arm_matches_closed_form_and_lagrangian(convention, gravity):
    """M, C, G, X, J, Y_k and Y_d a_d of the DH-built arm against planar2's closed
    forms, and M, G against T, U of the two point masses summed by hand."""
    arm = paper_dh(convention, gravity, known_zeros=True)
    ref = PlanarTwoLink(gravity=gravity)
    ak, ad = arm.nominal_params()
    np.testing.assert_allclose(ak, [L1, L2], rtol=1e-15)
    ak0, ad0 = ref.kinematic_params(BODY), ref.dynamic_params(BODY)

    def lagrangian_m_g(q):
        def pc(q_):  # centres of mass
            c1 = jnp.array([jnp.cos(q_[0]), jnp.sin(q_[0])])
            c12 = jnp.array([jnp.cos(q_[0] + q_[1]), jnp.sin(q_[0] + q_[1])])
            return LG1 * c1, L1 * c1 + LG2 * c12
        def kinetic(qd):
            v1, v2 = jax.jvp(pc, (q,), (qd,))[1]
            return 0.5 * (M1 * v1 @ v1 + M2 * v2 @ v2)
        potential = lambda q_: (M1 * pc(q_)[0][1] + M2 * pc(q_)[1][1]) * (G if gravity else 0.0)
        return jax.hessian(kinetic)(jnp.zeros(2)), jax.grad(potential)(q)

    def closed(q, qd, qdr, qddr):
        m_l, g_l = lagrangian_m_g(q)
        return dict(ML=m_l, GL=g_l, M=ref.inertia(q, ad0), C=ref.coriolis(q, qd, ad0), X=ref.forward_kinematics(q, ak0),
                    J=ref.jacobian(q, ak0), Yk=ref.kinematic_regressor(q, qd),
                    tau=ref.dynamic_regressor(q, qd, qdr, qddr) @ ad0)

    args = rand(2, 4)
    got = evaluate(arm, *args, keys=("M", "G", "Cs", "X", "J", "Yk", "Y"))
    want = {k: np.asarray(v) for k, v in jax.jit(jax.vmap(closed))(*args).items()}
    assert rel(got["M"], want["ML"]) < 1e-13
    assert np.max(np.abs(got["G"] - want["GL"])) < 1e-12 * (1 + np.max(np.abs(want["GL"])))
    assert rel(got["M"], want["M"]) < 1e-13
    assert rel(got["Cs"], want["C"]) < 1e-13
    for key in ("X", "J", "Yk"):
        assert rel(got[key], want[key]) < 1e-14, key
    assert rel(np.einsum("bij,j->bi", got["Y"], ad), want["tau"]) < 1e-13


def _theta_rows(arm, gravity):
    """The paper's θ1..θ5 as rows over the modified-DH arm's π (link frames on the joints)."""
    k = np.zeros((5 if gravity else 3, arm.n_pi))
    ix = arm.pi_names.index
    k[0, [ix("link1.Izz"), ix("link2.Izz"), ix("link2.m")]] = [1.0, 1.0, L1**2]
    k[1, ix("link2.mcx")] = L1
    k[2, ix("link2.Izz")] = 1.0
    if gravity:
        k[3, [ix("link1.mcx"), ix("link2.m")]] = [G, G * L1]
        k[4, ix("link2.mcx")] = G
    return k


@pytest.mark.parametrize("gravity", [False, True], ids=["no-gravity", "gravity"])
def test_paper_arm_base_parameters(gravity):
    """Base sets: the full 10-per-link model of a planar 2R has the classical
    4 (no gravity: ZZ1R, ZZ2, MX2, MY2) or 6 (+ MX1R, MY1); with the point
    masses' zero entries known, 3 or 4, spanning exactly what θ1..θ5 span (θ5 = g θ2 / l1)."""
    full = paper_dh("modified", gravity)
    assert full.n_d == (6 if gravity else 4)
    arm = paper_dh("modified", gravity, known_zeros=True)
    assert arm.n_d == (4 if gravity else 3)
    k, theta = np.asarray(arm.base_map), _theta_rows(arm, gravity)
    assert np.linalg.matrix_rank(theta, tol=1e-10) == arm.n_d
    assert np.linalg.matrix_rank(np.vstack([k, theta]), tol=1e-10) == arm.n_d
    # The paper's coordinates as an explicit base map: a_d = θ exactly.
    if not gravity:
        user = paper_dh("modified", gravity, known_zeros=True, base_map=theta)
        np.testing.assert_allclose(user.nominal_params()[1], PlanarTwoLink().dynamic_params(BODY), rtol=1e-14)


def test_base_map_that_misses_the_identifiable_space_is_rejected():
    arm = paper_dh("modified", False, known_zeros=True)
    theta = _theta_rows(arm, False)
    with pytest.raises(ModelError, match="do not span"):
        paper_dh("modified", False, known_zeros=True, base_map=np.vstack([theta[:2], np.eye(arm.n_pi)[0]]))
    with pytest.raises(ModelError, match="independent rows"):
        paper_dh("modified", False, known_zeros=True, base_map=theta[:2])
    with pytest.raises(ModelError, match="not an inertial parameter"):
        paper_dh("modified", False, known_zeros=True, base_map=[{"link3.m": 1.0}] * 3)


# -- any arm: invariants --------------------------------------------------------------------
@pytest.mark.parametrize("name", ["arm3", "planar2r"])
def test_properties_1_and_2(name, request):
    """Property 1: ξᵀ(Ṁ − 2C)ξ = 0 with Ṁ by jax.jacfwd; Property 2:
    Y_d a_d = M q̈_r + C q̇_r + G; J q̇ = Y_k a_k (Eq. (6)) at a random a_k; and
    the base set reproduces the full π: Y_d β = Y_π π."""
    arm = request.getfixturevalue(name)
    q, qd, qdr, qddr, xi = rand(arm.n_q, 5)
    ak_r = jnp.asarray(rng.normal(size=arm.n_k))
    out = evaluate(arm, q, qd, qdr, qddr, a_k=ak_r, keys=("Mdot", "C", "Y", "M", "G", "J", "Yk", "Ypi"))
    _, ad = arm.nominal_params()
    skew = out["Mdot"] - 2 * out["C"]
    assert np.max(np.abs(np.einsum("bi,bij,bj->b", xi, skew, xi))) < 1e-12 * np.max(np.abs(out["Mdot"]))
    lhs = out["Y"] @ np.asarray(ad)
    rhs = (np.einsum("bij,bj->bi", out["M"], qddr) + np.einsum("bij,bj->bi", out["C"], qdr) + out["G"])
    assert rel(lhs, rhs) < 1e-12
    assert rel(np.einsum("bij,bj->bi", out["J"], qd), out["Yk"] @ np.asarray(ak_r)) < 1e-13
    assert rel(lhs, out["Ypi"] @ np.asarray(arm.pi_nominal)) < 1e-12


def test_base_set_size_is_the_rank_of_pinocchios_regressor(arm3):
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(DATA / "arm3.urdf"))
    data = model.createData()
    rows = [pin.computeJointTorqueRegressor(model, data, _pin_q(model, q), v, a).copy()
            for q, v, a in rng.normal(size=(40, 3, 3))]
    sv = np.linalg.svd(np.vstack(rows), compute_uv=False)
    assert arm3.n_d == int(np.sum(sv > 1e-10 * sv[0])) < arm3.n_pi


# -- against Pinocchio and MuJoCo ---------------------------------------------------------
def _pin_q(model, q):
    """Pinocchio's configuration: (cos, sin) for a continuous joint."""
    out = []
    for j in model.joints[1:]:
        out += [np.cos(q[j.idx_v]), np.sin(q[j.idx_v])] if j.nq == 2 else [q[j.idx_v]]
    return np.array(out)


def _pin_order(y):
    """Pinocchio's per-link [m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] columns to ours [.., Ixz, Iyy, ..]."""
    n = y.shape[-1] // 10
    perm = np.concatenate([10 * b + np.array([0, 1, 2, 3, 4, 5, 7, 6, 8, 9]) for b in range(n)])
    return y[..., perm]


CASES = [("arm3", "arm3.urdf", "tool_link", (0.05, -0.02, 0.03), (0.0, 0.0, -9.81)),
         ("planar2r", "planar2r.urdf", "hand", (0.1, 0.02, 0.0), (0.0, -9.81, 0.0))]


@pytest.mark.parametrize("name,file,tip,tool,gravity", CASES, ids=[c[0] for c in CASES])
def test_against_pinocchio(name, file, tip, tool, gravity, request):
    """M (crba, symmetrised), C(q, q̇) q̇ (computeCoriolisMatrix), G, rnea, the
    tool position, and the Slotine–Li regressor from computeJointTorqueRegressor
    (spec section 9), each to 1e-9 relative."""
    pin = pytest.importorskip("pinocchio")
    arm = request.getfixturevalue(name)
    model = pin.buildModelFromUrdf(str(DATA / file))
    model.gravity.linear = np.asarray(gravity)
    data = model.createData()
    pi = np.asarray(arm.pi_nominal)
    pin_pi = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    assert rel(pi, _pin_order(pin_pi)) < 1e-12
    q, v, a, qr, qrr = (rng.normal(size=(4, arm.n_q)) for _ in range(5))
    out = evaluate(arm, *(jnp.asarray(x) for x in (q, v, qr, qrr)), keys=("M", "C", "G", "Ypi", "p"))
    tau = evaluate(arm, *(jnp.asarray(x) for x in (q, v, v, a)), keys=("Ypi",))["Ypi"] @ pi
    worst = 0.0
    for b in range(4):
        pq = _pin_q(model, q[b])
        m = pin.crba(model, data, pq)
        m = np.triu(m) + np.triu(m, 1).T
        z = np.zeros(arm.n_q)
        reg = lambda vel, acc: _pin_order(pin.computeJointTorqueRegressor(model, data, pq, vel, acc).copy())
        y_sl = reg(z, qrr[b]) + 0.5 * (reg(v[b] + qr[b], z) - reg(v[b], z) - reg(qr[b], z) + reg(z, z))
        cv = pin.computeCoriolisMatrix(model, data, pq, v[b]) @ v[b]
        g = pin.computeGeneralizedGravity(model, data, pq)
        rnea = pin.rnea(model, data, pq, v[b], a[b])
        pin.forwardKinematics(model, data, pq)
        pin.updateFramePlacements(model, data)
        tool_pos = data.oMf[model.getFrameId(tip)].act(np.asarray(tool))
        errs = [rel(out["M"][b], m), rel(out["C"][b] @ v[b], cv), rel(out["G"][b], g), rel(tau[b], rnea),
                rel(out["Ypi"][b], y_sl), rel(out["p"][b], tool_pos)]
        worst = max(worst, *errs)
        assert max(errs) < 1e-9, errs
    print(f"{name}: Pinocchio max relative difference {worst:.1e}")


@pytest.mark.parametrize("name,file,tip,tool,gravity", CASES, ids=[c[0] for c in CASES])
def test_against_mujoco(name, file, tip, tool, gravity, request):
    """M (mj_fullM), C q̇ + G (qfrc_bias) and inverse dynamics (mj_inverse), MuJoCo
    loading the same URDF; armature, damping, limits and contacts off."""
    mujoco = pytest.importorskip("mujoco")
    arm = request.getfixturevalue(name)
    mj = mujoco.MjModel.from_xml_path(str(DATA / file))
    mj.opt.gravity[:] = gravity
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert not np.any(mj.dof_armature) and not np.any(mj.dof_damping)
    d = mujoco.MjData(mj)
    _, ad = arm.nominal_params()
    q, v, a = (rng.normal(size=(4, arm.n_q)) for _ in range(3))
    out = evaluate(arm, *(jnp.asarray(x) for x in (q, v, v, a)), keys=("M", "C", "G", "Y"))
    worst = 0.0
    for b in range(4):
        d.qpos[:], d.qvel[:], d.qacc[:] = q[b], v[b], a[b]
        mujoco.mj_forward(mj, d)
        m = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, d, m)
        bias = d.qfrc_bias.copy()
        d.qacc[:] = a[b]
        mujoco.mj_inverse(mj, d)
        errs = [rel(out["M"][b], m), rel(out["C"][b] @ v[b] + out["G"][b], bias),
                rel(out["Y"][b] @ np.asarray(ad), d.qfrc_inverse)]
        worst = max(worst, *errs)
        assert max(errs) < 1e-9, errs
    print(f"{name}: MuJoCo max relative difference {worst:.1e}")


def _hom(rot=np.eye(3), t=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, t
    return m


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_joint_positions_of_a_dh_arm_by_hand(convention):
    """A 3-DOF spatial DH arm, every value distinct: the joints' origins from the
    DH matrices multiplied out by hand, the base origin first when the first
    joint is away from it (the modified table's first row), the tool last, equal
    to the task map X."""
    table = [dict(a=0.3, alpha=np.pi / 2, d=0.45, theta=0.1, mass=1.0),
             dict(a=0.7, alpha=-0.4, d=0.12, theta=-0.2, mass=1.1),
             dict(a=0.5, alpha=0.3, d=-0.08, theta=0.3, mass=0.9)]
    tool = np.array([0.06, -0.04, 0.09])
    arm = from_dh(table, convention=convention, tool=tuple(tool), parameters="full")
    assert arm.n_x == 3
    q = np.array([0.4, -0.9, 1.3])
    rx = lambda a: _hom(np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]))
    t, pts = np.eye(4), []
    for row, qi in zip(table, q):
        link = [_hom(_rz(qi + row["theta"])), _hom(t=(0, 0, row["d"])), _hom(t=(row["a"], 0, 0)), rx(row["alpha"])]
        if convention == "standard":  # joint i at frame i-1's origin
            pts.append(t[:3, 3].copy())
            t = t @ link[0] @ link[1] @ link[2] @ link[3]
        else:  # frame i (on joint i) = Rx(α) Tx(a) Rz(q + θ) Tz(d)
            t = t @ link[3] @ link[2] @ link[0] @ link[1]
            pts.append(t[:3, 3].copy())
    hand = np.array(([[0.0, 0.0, 0.0]] if convention == "modified" else []) + pts + [t[:3, :3] @ tool + t[:3, 3]])
    ak = arm.nominal_params()[0]
    got = np.asarray(arm.joint_positions(jnp.asarray(q), ak))
    np.testing.assert_allclose(got, hand, atol=1e-13)
    np.testing.assert_allclose(got[-1], arm.forward_kinematics(jnp.asarray(q), ak), atol=1e-14)


def test_joint_positions_of_a_urdf_arm_against_pinocchio(arm3, planar2r):
    """Every joint's origin (Pinocchio's ``oMi``) after the base origin (arm3 is
    mounted off it), then the tool point; planar2r's projected onto its plane."""
    pin = pytest.importorskip("pinocchio")
    for arm, file, tip, tool in (arm3, "arm3.urdf", "tool_link", (0.05, -0.02, 0.03)), \
            (planar2r, "planar2r.urdf", "hand", (0.1, 0.02, 0.0)):
        model = pin.buildModelFromUrdf(str(DATA / file))
        data = model.createData()
        q = rng.normal(size=arm.n_q)
        pin.forwardKinematics(model, data, _pin_q(model, q))
        pin.updateFramePlacements(model, data)
        want = np.array([data.oMi[j].translation for j in range(1, model.njoints)]
                        + [data.oMf[model.getFrameId(tip)].act(np.asarray(tool))])
        ak = arm.nominal_params()[0]
        got = np.asarray(arm.joint_positions(jnp.asarray(q), ak))
        if arm.plane is not None:
            want = want @ np.asarray(arm.plane).T
        np.testing.assert_allclose(got[-len(want):], want, atol=1e-12)
        np.testing.assert_allclose(got[-1], arm.forward_kinematics(jnp.asarray(q), ak), atol=1e-14)
    assert len(arm3.joint_positions(jnp.zeros(3), arm3.nominal_params()[0])) == 5  # origin, 3 joints, tool


def test_armature_and_friction():
    """Rotor inertia adds I_a q̈_r (column q̈_r), viscous friction F_v q̇_r."""
    table = [dict(a=0.8, alpha=0.0, d=0.1, mass=1.1, com=[-0.3, 0.02, 0.01], inertia=[0.02, 0.001, 0, 0.03, 0, 0.025],
                  armature=0.05, damping=0.4),
             dict(a=0.6, mass=0.7, com=[-0.25, 0.0, 0.03], inertia=[0.01, 0, 0.002, 0.02, 0, 0.018], armature=0.03,
                  damping=0.2)]
    arm = from_dh(table, gravity=(0, 0, -9.81), armature=True, friction=True, parameters="full")
    assert (arm.n_x, arm.n_pi) == (2, 24) and arm.pi_names[-4:] == ("joint1.Ia", "joint2.Ia", "joint1.Fv", "joint2.Fv")
    pi = np.asarray(arm.pi_nominal)
    rigid = jnp.asarray(np.concatenate([pi[:20], np.zeros(4)]))  # the same links without rotors and friction
    args = rand(2, 4)
    got, base = evaluate(arm, *args, keys=("Y", "M", "C", "Cs")), evaluate(arm, *args, a_d=rigid, keys=("Y", "M"))
    q, qd, qdr, qddr = (np.asarray(x) for x in args)
    want = base["Y"] @ np.asarray(rigid) + np.array([0.05, 0.03]) * qddr + np.array([0.4, 0.2]) * qdr
    assert rel(got["Y"] @ pi, want) < 1e-12
    np.testing.assert_allclose(got["M"] - base["M"], np.broadcast_to(np.diag([0.05, 0.03]), got["M"].shape), atol=1e-14)
    np.testing.assert_allclose(got["C"] - got["Cs"], np.broadcast_to(np.diag([0.4, 0.2]), got["M"].shape), atol=1e-14)
    # Every agent at once (the component-major layout: trailing axes), as one agent at a time.
    a_d = arm.nominal_params()[1]
    q2, qd2 = jnp.stack([q[0], q[0][::-1]], -1), jnp.stack([qd[0], 2 * qd[0]], -1)  # (n_q, 2)
    c2 = arm.coriolis(q2, qd2, jnp.stack([a_d, 0.9 * a_d], -1))
    for k, s in enumerate((1.0, 0.9)):
        np.testing.assert_allclose(c2[..., k], arm.coriolis(q2[:, k], qd2[:, k], s * a_d), rtol=1e-13, atol=1e-14)


# -- bad descriptions -----------------------------------------------------------------------
LINK = '<link name="{0}"><inertial><mass value="{1}"/><inertia ixx="0.01" iyy="0.01" izz="0.01"/></inertial></link>'
JOINT = ('<joint name="{0}" type="{1}"><parent link="{2}"/><child link="{3}"/><origin xyz="{4}"/>'
         '<axis xyz="0 0 1"/></joint>')


def _urdf(tmp_path, links, joints, name="bad.urdf"):
    path = tmp_path / name
    path.write_text("<robot name='r'>" + "".join(links) + "".join(joints) + "</robot>")
    return path


def _chain(kind2="revolute", mass2="1.0", extra_links=(), extra_joints=(), kind1="revolute"):
    links = [LINK.format("base", 1.0), LINK.format("l1", 1.0), LINK.format("l2", mass2), *extra_links]
    joints = [JOINT.format("j1", kind1, "base", "l1", "0 0 0.1"), JOINT.format("j2", kind2, "l1", "l2", "0.5 0 0"),
              *extra_joints]
    return links, joints


@pytest.mark.parametrize("case,match", [
    ("floating", "floating"), ("planar", "planar"), ("floating root", "'j1' is of type 'floating'"),
    ("planar root", "'j1' is of type 'planar'"), ("prismatic", "prismatic"), ("zero mass", "mass = 0.0"),
    ("negative mass", "mass = -1.0"), ("not pd", "not positive definite"), ("triangle", "triangle"),
    ("missing link", "'ghost'"), ("loop", "closed loop"), ("branching", "branches"), ("no base", "'nowhere'"),
    ("redundant", "Assumption 2"), ("side branch", "branches off")])
def test_bad_urdf(tmp_path, case, match):
    base, tip = "base", "l2"
    if case in ("floating", "planar", "prismatic"):
        links, joints = _chain(kind2=case)
    elif case.endswith("root"):
        links, joints = _chain(kind1=case.split()[0])
    elif case == "zero mass":
        links, joints = _chain(mass2="0.0")
    elif case == "negative mass":
        links, joints = _chain(mass2="-1.0")
    elif case in ("not pd", "triangle"):
        ixx = "-0.01" if case == "not pd" else "0.001"
        bad = f'<link name="l3"><inertial><mass value="1"/><inertia ixx="{ixx}" iyy="0.001" izz="0.01"/></inertial></link>'
        links, joints = _chain(extra_links=[bad], extra_joints=[JOINT.format("j3", "revolute", "l2", "l3", "0.4 0 0")])
        tip = "l3"
    elif case == "missing link":
        links, joints = _chain(extra_joints=[JOINT.format("j3", "revolute", "l2", "ghost", "0.4 0 0")])
    elif case == "loop":
        links, joints = _chain(extra_joints=[JOINT.format("j3", "revolute", "base", "l2", "0.4 0 0")])
    elif case == "branching":
        links, joints = _chain(extra_links=[LINK.format("l3", 1.0)],
                               extra_joints=[JOINT.format("j3", "revolute", "l1", "l3", "0.4 0 0")])
        tip = None
    elif case == "no base":
        links, joints = _chain()
        base = "nowhere"
    elif case == "redundant":
        links, joints = _chain(extra_links=[LINK.format("l3", 1.0)],
                               extra_joints=[JOINT.format("j3", "revolute", "l2", "l3", "0.4 0 0")])
        tip = "l3"
    else:  # a moving joint hanging off the chain
        links, joints = _chain(extra_links=[LINK.format("l3", 1.0)],
                               extra_joints=[JOINT.format("j3", "revolute", "l1", "l3", "0.4 0 0")])
    path = _urdf(tmp_path, links, joints)
    with pytest.raises(ModelError, match=match) as err:
        from_urdf(path, base, tip, tool=(0.3, 0.0, 0.0))
    assert "bad.urdf" in str(err.value)


def test_good_small_urdf_and_bad_dh(tmp_path):
    """The chain the bad cases start from loads (a planar 2R); DH rejects prismatic rows."""
    arm = from_urdf(_urdf(tmp_path, *_chain()), "base", "l2", tool=(0.3, 0.0, 0.0), parameters="full")
    assert (arm.n_q, arm.n_x, arm.k_names) == (2, 2, ("j2.x", "tool.x"))
    with pytest.raises(ModelError, match="prismatic"):
        from_dh([dict(a=1.0, mass=1.0, joint="prismatic"), dict(a=1.0, mass=1.0)])
    with pytest.raises(ModelError, match="Assumption 2"):
        from_dh([dict(a=1.0, mass=1.0), dict(a=1.0, mass=1.0), dict(a=1.0, mass=1.0)])
    with pytest.raises(ModelError, match="mass = 0"):
        from_dh([dict(a=1.0, mass=0.0), dict(a=1.0, mass=1.0)])


# -- scenarios --------------------------------------------------------------------------------
def test_planar2_generic_field_equals_sim2():
    """The embedded planar2_generic (DH arm, θ1..θ3 through its base map) has
    sim2's parameters and vector field: at t = 0 (agent 4 singular, damped) and
    at a random state, through the generic path (closed form not applicable)."""
    import mrmjax.laws
    gen, ref = mrmjax.load_scenario("planar2_generic"), mrmjax.load_scenario("sim2")
    assert mrmjax.implementation(gen.params) is None and mrmjax.implementation(ref.params) is not None
    np.testing.assert_allclose(gen.params.a_d, ref.params.a_d, rtol=1e-15)
    np.testing.assert_allclose(gen.params.a_k, ref.params.a_k, rtol=1e-15)
    field = lambda p, y, t: mrmjax.evaluate(p, y, t)[0]
    states = [gen.state0, gen.state0.replace(q=gen.state0.q + 0.3, qd=-gen.state0.qd, ahat_d=gen.state0.ahat_d * 1.7)]
    for y in states:
        a = jax.jit(field)(gen.params, y, jnp.asarray(0.4))
        b = jax.jit(field)(ref.params, y, jnp.asarray(0.4))
        for x, z in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            assert np.max(np.abs(x - z)) <= 1e-11 * (1 + np.max(np.abs(z)))


def test_serial_arms_stay_float32():
    """A float32 scenario of a serial arm is float32 through the whole field (the
    model's NumPy float64 constants must not promote it), and the float32 field
    of planar2_generic is within float32's accuracy of the float64 one (that
    program is test_planar2_generic_field_equals_sim2's, loaded from the cache)."""
    field = lambda p, y, t: mrmjax.evaluate(p, y, t)[0]
    for name in ("spatial3", "planar2_generic"):
        sc = mrmjax.load_scenario(name, dtype=jnp.float32)
        out = jax.eval_shape(field, sc.params, sc.state0, jnp.asarray(0.4, jnp.float32))
        assert {leaf.dtype for leaf in jax.tree.leaves(out)} == {jnp.dtype(jnp.float32)}, name
    g32, g64 = mrmjax.load_scenario("planar2_generic", dtype=jnp.float32), mrmjax.load_scenario("planar2_generic")
    a = jax.jit(field)(g32.params, g32.state0, jnp.asarray(0.4, jnp.float32))
    b = jax.jit(field)(g64.params, g64.state0, jnp.asarray(0.4))
    for x, z in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        assert np.max(np.abs(np.asarray(x, np.float64) - z)) <= 1e-4 * (1 + np.max(np.abs(z)))


@pytest.mark.slow
def test_planar2_generic_rollout_equals_sim2():
    """X of planar2_generic and sim2 over the stiff start (0.05 s, RK4 at 2.5e-5)
    to 1e-9 m. Slow: the generic field's rollout compiles for ≈ 40 s here."""
    gen, ref = mrmjax.load_scenario("planar2_generic"), mrmjax.load_scenario("sim2")
    run = lambda sc: mrmjax.simulate(sc.params, sc.state0, 0.05, save_every=0.01, integrator=mrmjax.RK4(dt=2.5e-5))
    assert np.max(np.abs(run(gen).ys["X"] - run(ref).ys["X"])) < 1e-9


def test_scenario_keys(tmp_path):
    """model = "urdf" with a file relative to the scenario; bad keys and models named."""
    urdf = tmp_path / "arm.urdf"
    urdf.write_text((DATA / "planar2r.urdf").read_text())
    sub = tmp_path / "runs"
    sub.mkdir()
    (sub / "s.toml").write_text('extends = "sim2"\n[robot]\nmodel = "urdf"\nfile = "../arm.urdf"\n'
                                'base_link = "base"\ntip_link = "hand"\ntool = [0.1, 0.02, 0.0]\n'
                                'parameters = "full"\n[initial]\nahat_d = %s\nahat_k = %s\n'
                                % ([0.0] * 20, [0.9, 0.1, 0.0, 0.1, 0.0]))
    sc = mrmjax.load_scenario(sub / "s.toml")
    assert sc.params.robot.n_d == 20 and sc.params.a_k.shape == (4, 5)
    cases = [({"robot": {"model": "scara"}}, "robot.model = 'scara' is unknown"),
             ({"robot": {"model": "dh"}}, "robot.table is missing"),
             ({"robot": {"model": "urdf", "file": "nope.urdf", "base_link": "a", "tip_link": "b"}}, "nope.urdf"),
             ({"robot": {"model": "dh", "table": [{"a": 1.0, "mass": 1.0}] * 2, "l1": 2.0}}, "robot.l1"),
             ({"robot": {"model": "dh", "table": [{"a": 1.0, "mass": 1.0, "colour": 1}] * 2}}, "colour"),
             ({"robot": {"model": "planar2", "tool": [0, 0, 0]}}, "robot.tool applies"),
             ({"robot": {"model": "dh", "table": [{"a": 1.0, "mass": 1.0}] * 2, "parameters": "all"}}, "parameters")]
    for over, match in cases:
        with pytest.raises(mrmjax.ScenarioError, match=match):
            mrmjax.load_scenario(over | {"extends": "sim2"})


def test_spatial_team_generic_field_is_finite():
    """A 3-arm team of a 3-D arm with a 3-D leader through evaluate_generic:
    nothing in the pipeline assumes a 2-D task. A DH arm of point masses, whose
    program compiles in 6 s of CPU here against arm3.urdf's 15 s (the suite's
    budget); arm3 itself is checked against Pinocchio and MuJoCo above."""
    from mrmjax.network._system import Params, evaluate_generic, initial_state
    n = 3
    arm3 = from_dh([dict(alpha=np.pi / 2, d=0.4, mass=1.0), dict(a=0.5, mass=1.2), dict(a=0.35, mass=0.7)])
    ak, ad = arm3.nominal_params()
    lead = mrmjax.LeaderFunction(lambda t: jnp.array([0.5 + 0.1 * jnp.cos(t), 0.1 * jnp.sin(t), 0.6 + 0.05 * t]))
    gains = mrmjax.load_scenario("sim2").params.gains
    params = Params(graph=mrmjax.make_graph(mrmjax.ring(n), [1.0, 0.0, 0.0]), gains=gains, leader=lead, a_k=jnp.tile(ak, (n, 1)), a_d=jnp.tile(ad, (n, 1)),
                    base=jnp.zeros((n, 3)), w0=jnp.asarray(1e-3), mu0=jnp.asarray(1e-2), robot=arm3, law=mrmjax.laws.resolve("c29"))
    q = jnp.asarray(rng.uniform(-1, 1, (n, 3)))
    y = initial_state(params, q, jnp.zeros((n, 3)), jnp.zeros((n, 3)), 1.1 * params.a_k, 0.8 * params.a_d)
    d, aux = jax.jit(evaluate_generic)(params, y, jnp.asarray(0.0))
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves((d, aux)))
    assert d.qd.shape == (n, 3) and d.vhat.shape == (n, 3)


# -- MJCF -------------------------------------------------------------------------------------
def test_mjcf_against_mujoco():
    """The MJCF reader on arm3.xml (MuJoCo's own compile of arm3.urdf: frames,
    quaternions, the tool link merged): the same π as the URDF reader (to the
    file's 6 digits), and M, C q̇ + G, inverse dynamics as MuJoCo's to 1e-9."""
    mujoco = pytest.importorskip("mujoco")
    from mrmjax.robots import from_mjcf
    arm = from_mjcf(DATA / "arm3.xml", "world", "link3", tool=(0.1, 0.02, -0.03), parameters="full")
    urdf = from_urdf(DATA / "arm3.urdf", "world_base", "tool_link", parameters="full")
    assert (arm.n_q, arm.n_x) == (3, 3)
    np.testing.assert_allclose(arm.pi_nominal, urdf.pi_nominal, atol=1e-6)
    mj = mujoco.MjModel.from_xml_path(str(DATA / "arm3.xml"))
    d = mujoco.MjData(mj)
    q, v, a = (rng.normal(size=(3, 3)) for _ in range(3))
    out = evaluate(arm, *(jnp.asarray(x) for x in (q, v, v, a)), keys=("M", "C", "G", "Y"))
    _, ad = arm.nominal_params()
    for b in range(3):
        d.qpos[:], d.qvel[:], d.qacc[:] = q[b], v[b], a[b]
        mujoco.mj_forward(mj, d)
        m = np.zeros((3, 3))
        mujoco.mj_fullM(mj, d, m)
        bias = d.qfrc_bias.copy()
        d.qacc[:] = a[b]  # mj_forward overwrote it
        mujoco.mj_inverse(mj, d)
        assert rel(out["M"][b], m) < 1e-9
        assert rel(out["C"][b] @ v[b] + out["G"][b], bias) < 1e-9
        assert rel(out["Y"][b] @ np.asarray(ad), d.qfrc_inverse) < 1e-9


@pytest.mark.parametrize("body,match", [
    ('<freejoint/>', "free joint"), ('<joint type="slide"/>', "slide"), ('<joint pos="0.1 0 0"/>', "off the body"),
    ('<joint/><joint/>', "2 joints"), ('<joint/>', "no <inertial>")])
def test_bad_mjcf(tmp_path, body, match):
    inertial = "" if match == "no <inertial>" else '<inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.02 0.02"/>'
    text = (f'<mujoco><worldbody><body name="a" pos="0 0 0.1">{inertial}{body}'
            f'<body name="b" pos="0.5 0 0"><inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.02 0.02"/>'
            f'<joint/></body></body></worldbody></mujoco>')
    path = tmp_path / "bad.xml"
    path.write_text(text)
    from mrmjax.robots import from_mjcf
    with pytest.raises(ModelError, match=match) as err:
        from_mjcf(path, "world", "b", tool=(0.3, 0, 0))
    assert "bad.xml" in str(err.value)
    with pytest.raises(ModelError, match="'c' is not in the file"):
        from_mjcf(path, "world", "c")
