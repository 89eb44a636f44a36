"""The MJCF quadrotor: compiles cleanly, named, hovers, decouples roll from yaw; MuJoCo conventions pinned."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from toa5g.assets import QUADROTOR_XML, SCENE_XML
from toa5g.env import QuadrotorPhysics, builtin_motion
from toa5g.estimators import G_W, quat_to_rot


@pytest.mark.parametrize("xml", [SCENE_XML, QUADROTOR_XML], ids=lambda p: p.name)
def test_scene_compiles_and_steps_without_warnings(xml):
    m = mujoco.MjModel.from_xml_path(str(xml))
    d = mujoco.MjData(m)
    if m.nkey:
        mujoco.mj_resetDataKeyframe(m, d, 0)
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert d.warning.number.sum() == 0
    assert np.all(np.isfinite(d.qpos))


def test_every_element_is_named():
    m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    kinds = {
        "body": (m.nbody, mujoco.mjtObj.mjOBJ_BODY, 1),  # the world body is unnamed by definition
        "geom": (m.ngeom, mujoco.mjtObj.mjOBJ_GEOM, 0),
        "site": (m.nsite, mujoco.mjtObj.mjOBJ_SITE, 0),
        "joint": (m.njnt, mujoco.mjtObj.mjOBJ_JOINT, 0),
        "actuator": (m.nu, mujoco.mjtObj.mjOBJ_ACTUATOR, 0),
        "sensor": (m.nsensor, mujoco.mjtObj.mjOBJ_SENSOR, 0),
        "light": (m.nlight, mujoco.mjtObj.mjOBJ_LIGHT, 0),
        "key": (m.nkey, mujoco.mjtObj.mjOBJ_KEY, 0),
    }
    for kind, (n, obj, first) in kinds.items():
        for i in range(first, n):
            assert mujoco.mj_id2name(m, obj, i), f"unnamed {kind} #{i}"


def test_mass_and_inertia_match_the_readme():
    ph = QuadrotorPhysics()
    assert ph.mass == pytest.approx(1.0, abs=1e-9)
    inertia = np.sort(ph.model.body_inertia[ph.body_id])
    assert inertia == pytest.approx([5.23e-3, 5.23e-3, 9.98e-3], rel=2e-3)
    # hover keyframe thrust carries exactly the weight
    key = ph.model.key("hover")
    assert key.ctrl.sum() == pytest.approx(ph.mass * 9.81, rel=1e-6)


def test_hover_keyframe_holds_position():
    ph = QuadrotorPhysics()
    ph.reset("hover")
    p0 = ph.data.qpos[:3].copy()
    for _ in range(1000):
        mujoco.mj_step(ph.model, ph.data)
    assert np.linalg.norm(ph.data.qpos[:3] - p0) < 0.01


def test_roll_command_does_not_leak_into_yaw():
    ph = QuadrotorPhysics()
    ph.reset("hover")
    hover = ph.model.key("hover").ctrl.copy()
    # more thrust on the left rotors (FL, RL), less on the right (FR, RR): a roll torque
    ph.data.ctrl[:] = hover + 0.05 * np.array([-1.0, 1.0, 1.0, -1.0])
    for _ in range(300):
        mujoco.mj_step(ph.model, ph.data)
    w_B = ph.data.qvel[3:6]
    assert abs(w_B[0]) > 0.5  # it rolls
    assert abs(w_B[2]) < 1e-9 and abs(w_B[1]) < 1e-9


def test_mujoco_conventions():
    """Pins the MuJoCo facts the code relies on (DESIGN.md, "MuJoCo facts")."""
    ph = QuadrotorPhysics()
    m, d = ph.model, ph.data
    ph.reset("hover")
    mujoco.mj_forward(m, d)
    # at rest the accelerometer reads +g along body z; the free joint quaternion is wxyz
    acc = d.sensordata[m.sensor("accelerometer").adr[0]:][:3]
    assert acc == pytest.approx([0.0, 0.0, 9.81], abs=1e-9)
    assert d.qpos[3:7] == pytest.approx([1, 0, 0, 0])
    # qvel[0:3] is v_WB in W and qvel[3:6] w_WB_B in B: rotate the body and check the frame sensors
    d.qpos[3:7] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]  # yaw 0.8 rad
    d.qvel[:] = [1.0, 0.0, 0.0, 0.3, 0.0, 0.0]
    mujoco.mj_forward(m, d)
    R = quat_to_rot(d.qpos[3:7])
    assert d.sensordata[m.sensor("gyro").adr[0]:][:3] == pytest.approx([0.3, 0.0, 0.0])
    p_before = d.qpos[:3].copy()
    d.ctrl[:] = m.key("hover").ctrl
    mujoco.mj_step(m, d)
    assert (d.qpos[:3] - p_before)[0] == pytest.approx(1e-3, rel=1e-3)  # moved along W x, not body x
    assert R[0, 0] == pytest.approx(np.cos(0.8))
    # noise attribute is metadata: two identical evaluations give identical sensors
    mujoco.mj_forward(m, d)
    s1 = d.sensordata.copy()
    mujoco.mj_forward(m, d)
    assert np.array_equal(s1, d.sensordata)


def test_mj_inverse_imu_matches_analytic_specific_force():
    motion = builtin_motion("figure8", 20.0)
    kin = motion.evaluate(np.arange(0.0, 20.0, 0.005))
    imu = QuadrotorPhysics().ideal_imu(kin)
    expected = np.einsum("nji,nj->ni", kin.R_WB, kin.a_WB - G_W)  # R_BW (a_WB − g_W)
    assert np.abs(imu.aproper_WB_B - expected).max() <= 1e-6
    assert np.abs(imu.w_WB_B - kin.w_WB_B).max() <= 1e-6


def test_base_station_markers_are_placed_and_hidden():
    ph = QuadrotorPhysics()
    ph.show_base_stations([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert ph.model.site("bs_1").pos == pytest.approx([4, 5, 6])
    assert ph.model.site("bs_1").rgba[3] == 1.0 and ph.model.site("bs_2").rgba[3] == 0.0
    with pytest.raises(ValueError, match="8 BS markers"):
        ph.show_base_stations(np.zeros((9, 3)))
