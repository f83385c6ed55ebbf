"""Locked joints (spec section 9): 6- and 7-DOF descriptions driven by three of
their joints, the others held at distinct non-zero values, against Pinocchio's
``buildReducedModel`` on example-robot-data's UR5 and Panda; the held links as
payload or left out; MJCF; example-robot-data found through the package;
scenarios; and every bad input."""

import importlib.metadata
import pathlib
import xml.etree.ElementTree as ET

import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.robots import ModelError, from_mjcf, from_urdf, robot_data_file
from test_serial import _pin_order, _pin_q, evaluate, rel

DATA = pathlib.Path(__file__).parent / "data"
rng = np.random.default_rng(11)

UR5 = "ur_description/urdf/ur5_robot.urdf"
PANDA = "panda_description/urdf/panda.urdf"
#: UR5 driven by shoulder_pan, shoulder_lift and elbow, the wrist centre (wrist_1's origin) its task point.
UR5_ARM = dict(base_link="base_link", tip_link="forearm_link", tool=(0.0, 0.0, 0.39225),
               locked={"wrist_1_joint": 0.3, "wrist_2_joint": -0.7, "wrist_3_joint": 1.1})
#: Panda driven by joints 1, 2 and 4: joint 3 locked in the chain, joints 5-7 and the fingers beyond it;
#: the task point is joint 5's origin.
PANDA_ARM = dict(base_link="panda_link0", tip_link="panda_link4", tool=(-0.0825, 0.384, 0.0),
                 locked={"panda_joint3": 0.4, "panda_joint5": -0.6, "panda_joint6": 1.2, "panda_joint7": 0.8,
                         "panda_finger_joint1": 0.013, "panda_finger_joint2": 0.027})
CASES = {"ur5": (UR5, UR5_ARM), "panda": (PANDA, PANDA_ARM)}


def _robot_data(relative):
    """A file of example-robot-data (in the test extra); the test is skipped where the package is absent."""
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install -e '.[test]')")
    return robot_data_file(relative)


@pytest.fixture(scope="module")
def arms():
    return {name: from_urdf(_robot_data(file), **kw) for name, (file, kw) in CASES.items()}


def _reduced(pin, file, locked):
    """Pinocchio's model of ``file`` with ``locked`` joints fixed at their values."""
    full = pin.buildModelFromUrdf(str(file))
    q_ref = pin.neutral(full)
    ids = [full.getJointId(name) for name in locked]
    for j, value in zip(ids, locked.values()):
        q_ref[full.joints[j].idx_q] = value
    return pin.buildReducedModel(full, ids, q_ref)


@pytest.mark.parametrize("name", list(CASES))
def test_against_pinocchios_reduced_model(name, arms):
    """π per moving link (the held links lumped in), then at 4 random states the
    task point X, M, C(q, q̇) q̇_r, G, Y_d a_d and the Slotine–Li regressor (spec
    section 9) of the reduced chain, each to 1e-9 relative; the base set's size
    is the rank of the reduced model's stacked regressor."""
    pin = pytest.importorskip("pinocchio")
    file, kw = CASES[name]
    arm = arms[name]
    model = _reduced(pin, _robot_data(file), kw["locked"])
    data = model.createData()
    assert arm.n_q == model.nv == 3
    pin_pi = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    assert rel(arm.pi_nominal, _pin_order(pin_pi)) < 1e-12
    q, v, qr, qrr = (rng.normal(size=(4, 3)) for _ in range(4))  # test_serial's batch: its kernels serve both
    out = evaluate(arm, *(jnp.asarray(x) for x in (q, v, qr, qrr)), keys=("X", "M", "C", "G", "Y", "Ypi"))
    a_d = np.asarray(arm.nominal_params()[1])
    worst, rows = 0.0, []
    for b in range(4):
        pq, z = _pin_q(model, q[b]), np.zeros(3)
        m = pin.crba(model, data, pq)
        m = np.triu(m) + np.triu(m, 1).T
        c_qr = pin.computeCoriolisMatrix(model, data, pq, v[b]) @ qr[b]
        g = pin.computeGeneralizedGravity(model, data, pq)
        reg = lambda vel, acc: _pin_order(pin.computeJointTorqueRegressor(model, data, pq, vel, acc).copy())
        y_sl = reg(z, qrr[b]) + 0.5 * (reg(v[b] + qr[b], z) - reg(v[b], z) - reg(qr[b], z) + reg(z, z))
        rows.append(reg(v[b], qrr[b]))
        pin.forwardKinematics(model, data, pq)
        pin.updateFramePlacements(model, data)
        x = data.oMf[model.getFrameId(kw["tip_link"])].act(np.asarray(kw["tool"]))
        errs = [rel(out["X"][b], x), rel(out["M"][b], m), rel(out["C"][b] @ qr[b], c_qr), rel(out["G"][b], g),
                rel(out["Y"][b] @ a_d, m @ qrr[b] + c_qr + g), rel(out["Ypi"][b], y_sl)]
        worst = max(worst, *errs)
        assert max(errs) < 1e-9, errs
    rows += [reg(*rng.normal(size=(2, 3))) for _ in range(30)]
    sv = np.linalg.svd(np.vstack(rows), compute_uv=False)
    assert arm.n_d == int(np.sum(sv > 1e-10 * sv[0])) < arm.n_pi
    print(f"{name}: Pinocchio (buildReducedModel) max relative difference {worst:.1e}")


def _without_wrist(tmp_path):
    """ur5_robot.urdf cut by hand at the forearm: the wrist links and joints deleted."""
    tree = ET.parse(_robot_data(UR5))
    root = tree.getroot()
    gone = {"wrist_1_link", "wrist_2_link", "wrist_3_link", "ee_link", "tool0"}
    for el in list(root):
        name = el.get("name") if el.tag == "link" else el.find("child").get("link") if el.tag == "joint" else None
        if name in gone:
            root.remove(el)
    tree.write(tmp_path / "ur5_cut.urdf")
    return tmp_path / "ur5_cut.urdf"


def test_payload(tmp_path):
    """``payload=False`` is the file cut by hand; the default keeps the wrist's
    1.219 + 1.219 + 0.1879 kg on the forearm; the locked values move the payload
    (its centre of mass), not the chain."""
    full = dict(UR5_ARM, parameters="full")
    kept = from_urdf(_robot_data(UR5), **full)
    left = from_urdf(_robot_data(UR5), **full, payload=False)
    cut = from_urdf(_without_wrist(tmp_path), **{k: v for k, v in full.items() if k != "locked"})
    assert left.pi_names == cut.pi_names and left.pi_nominal == cut.pi_nominal and left.ops == cut.ops
    pi_kept, pi_cut = np.asarray(kept.pi_nominal), np.asarray(cut.pi_nominal)
    np.testing.assert_array_equal(pi_kept[:20], pi_cut[:20])
    assert pi_kept[20] == pytest.approx(pi_cut[20] + 1.219 + 1.219 + 0.1879, rel=1e-15)
    other = from_urdf(_robot_data(UR5), **dict(full, locked={**UR5_ARM["locked"], "wrist_1_joint": -0.3}))
    assert other.ops == kept.ops and np.max(np.abs(np.subtract(other.pi_nominal, kept.pi_nominal)[21:24])) > 1e-3


def test_tip_beyond_its_own_locked_joint():
    """The tip link may be held by a locked joint (wrist_1_link, wrist_1_joint
    locked): the same arm as the forearm tip with the tool carried across it."""
    pin = pytest.importorskip("pinocchio")
    base = from_urdf(_robot_data(UR5), **dict(UR5_ARM, parameters="full"))
    tool = np.array([0.01, 0.093, -0.02])
    rot = pin.rpy.rpyToMatrix(0.0, np.pi / 2, 0.0) @ pin.AngleAxis(0.3, np.array([0.0, 1.0, 0.0])).matrix()
    on_wrist = from_urdf(_robot_data(UR5), **dict(UR5_ARM, tip_link="wrist_1_link", tool=tuple(tool),
                                                  parameters="full"))
    assert on_wrist.pi_nominal == base.pi_nominal and on_wrist.n_q == 3
    q = jnp.asarray(rng.normal(size=3))
    x = on_wrist.forward_kinematics(q, on_wrist.nominal_params()[0])
    moved = from_urdf(_robot_data(UR5), **dict(UR5_ARM, tool=tuple(rot @ tool + [0.0, 0.0, 0.39225]),
                                               parameters="full"))
    np.testing.assert_allclose(x, moved.forward_kinematics(q, moved.nominal_params()[0]), atol=1e-14)


def test_mjcf_locked_joints():
    """The MJCF reader on MuJoCo's compile of ur5_robot.urdf (tests/data/ur5.xml)
    with the same locked wrist: the URDF reader's a_k and π, with and without
    payload, to the file's 6 digits."""
    for payload in (True, False):
        kw = dict(UR5_ARM, parameters="full", payload=payload)
        urdf = from_urdf(_robot_data(UR5), **kw)
        mjcf = from_mjcf(DATA / "ur5.xml", "world", "forearm_link", **{k: v for k, v in kw.items() if "_link" not in k})
        np.testing.assert_allclose(mjcf.k_nominal, urdf.k_nominal, rtol=1e-5)
        np.testing.assert_allclose(mjcf.pi_nominal, urdf.pi_nominal, rtol=1e-5, atol=1e-6)


# -- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize("locked,match", [
    ({"wrist_4_joint": 0.1}, r"locked joint 'wrist_4_joint' is not in the file; .* elbow_joint, shoulder_lift_joint"),
    ({"ee_fixed_joint": 0.1}, r"'ee_fixed_joint' is fixed; .* drop it from locked"),
    ({"wrist_1_joint": "0.3"}, r"give a finite number \(radians\)"),
    ({"wrist_1_joint": float("nan")}, "finite number"),
    ({"wrist_1_joint": 7.0}, r"7.0 of joint 'wrist_1_joint' is outside its limits \[-6.28318530718, 6.28318530718\]"
                             r"; .* allow_outside_limits=True"),
    ({"wrist_1_joint": 0.3, "wrist_3_joint": 1.1},
     r"joint 'wrist_2_joint' \(revolute\) branches off the chain .*lock it with locked=\{'wrist_2_joint': 0.0\}"),
    ({}, r"joint 'wrist_1_joint' \(revolute\) branches off the chain 'base_link' → 'forearm_link'.* locked=")])
def test_bad_locked(locked, match):
    with pytest.raises(ModelError, match=match) as err:
        from_urdf(_robot_data(UR5), **dict(UR5_ARM, locked=locked))
    assert "ur5_robot.urdf" in str(err.value)


def test_limits_and_prismatic_joints():
    """Outside its limits only with allow_outside_limits=True (Panda's joint 4
    runs over [-3.0718, -0.0698]); a moving prismatic joint in the chain is
    refused with locking as the way out; the MJCF reader checks range."""
    lock = dict(PANDA_ARM["locked"], panda_joint3=3.0)
    with pytest.raises(ModelError, match=r"3.0 of joint 'panda_joint3' is outside its limits \[-2.8973, 2.8973\]"):
        from_urdf(_robot_data(PANDA), **dict(PANDA_ARM, locked=lock))
    arm = from_urdf(_robot_data(PANDA), **dict(PANDA_ARM, locked=lock, parameters="full"), allow_outside_limits=True)
    assert arm.n_q == 3
    with pytest.raises(ModelError, match=r"'panda_finger_joint1' is prismatic; .*locked=\{'panda_finger_joint1'"):
        from_urdf(_robot_data(PANDA), "panda_link4", "panda_leftfinger")
    mjcf = lambda locked: from_mjcf(DATA / "ur5.xml", "world", "forearm_link", tool=UR5_ARM["tool"], locked=locked)
    with pytest.raises(ModelError, match=r"ur5.xml: locked value -7.0 of joint 'wrist_2_joint' is outside its limits"
                                         r" \[-6.28319, 6.28319\]"):
        mjcf(dict(UR5_ARM["locked"], wrist_2_joint=-7.0))
    with pytest.raises(ModelError, match=r"ur5.xml: joint 'wrist_3_joint' \(hinge\) branches off .* locked="):
        mjcf({"wrist_1_joint": 0.3, "wrist_2_joint": -0.7})


def test_robot_data_file(monkeypatch, tmp_path):
    """Found through the installed distribution; a missing file lists what the
    robot's folder holds; without the package the error says how to install it."""
    path = _robot_data(UR5)
    assert path.is_file() and path.parts[-3:] == ("ur_description", "urdf", "ur5_robot.urdf")
    with pytest.raises(ModelError, match=r"'ur_description/urdf/ur6.urdf' is not in example-robot-data; .*"
                                         r"ur_description/urdf/ur5_robot.urdf"):
        robot_data_file("ur_description/urdf/ur6.urdf")
    with pytest.raises(ModelError, match="no 'ur7_description'; its robots are .*panda_description"):
        robot_data_file("ur7_description/urdf/ur7.urdf")

    def absent(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", absent)
    monkeypatch.setattr("sys.prefix", str(tmp_path))
    with pytest.raises(ModelError, match=r"example-robot-data is not installed; install it with pip install "
                                         r"'mrmjax\[robots\]'"):
        robot_data_file(UR5)


# -- scenarios ------------------------------------------------------------------------------
def test_scenario_locked(tmp_path, arms):
    """``[robot] file = "robot-data:..."`` with ``locked`` as an inline table
    gives test_against_pinocchios_reduced_model's arm, in [robot] and in a
    [[robot.group]] table (there with ``payload = false``); bad ``locked``
    tables are named."""
    _robot_data(UR5)
    (tmp_path / "ur5.toml").write_text(
        'extends = "spatial3"\n[robot]\nmodel = "urdf"\nfile = "robot-data:%s"\nbase_link = "base_link"\n'
        'tip_link = "forearm_link"\ntool = [0.0, 0.0, 0.39225]\ngravity = true\n'
        'locked = { wrist_1_joint = 0.3, wrist_2_joint = -0.7, wrist_3_joint = 1.1 }\n' % UR5)
    assert mrmjax.load_scenario(tmp_path / "ur5.toml").params.robot == arms["ur5"]
    cfg = mrmjax.read_config(tmp_path / "ur5.toml")
    group = {k: v for k, v in cfg["robot"].items() if k != "base"} | {
        "agents": [1, 2, 3, 4], "payload": False, "parameters": "full", "ahat_k": list(arms["ur5"].k_nominal),
        "ahat_d": [0.0] * 30}
    init = {k: v for k, v in cfg["initial"].items() if not k.endswith("_error")}
    team = mrmjax.load_scenario(cfg | {"robot": {"group": [group]}, "initial": init}).params.robot
    assert team.models[0].pi_nominal[20] == 2.275  # the forearm alone
    for locked, match in (({"wrist_1_joint": True}, "robot.locked must be a table of joint name = value"),
                          ([0.3], "robot.locked must be a table"),
                          ({"wrist_one": 0.3}, "robot: .*locked joint 'wrist_one' is not in the file")):
        with pytest.raises(mrmjax.ScenarioError, match=match):
            mrmjax.load_scenario(cfg | {"robot": cfg["robot"] | {"locked": locked}})
    with pytest.raises(mrmjax.ScenarioError, match="robot.locked does not apply to model = 'dh'"):
        mrmjax.load_scenario({"extends": "spatial3", "robot": {"locked": {"q1": 0.1}}})
