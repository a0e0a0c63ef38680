"""The generated MuJoCo model against the reference numbers (shared/reference/atmo-robot.md)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from atmo_deploy.vehicle import (
    ModelIndex,
    composite_inertia,
    default_vehicle,
    load_model,
    set_motor_state,
    set_tilt,
    static_hover_trim,
)

# atmo-robot.md section 2: rotor positions relative to the base COM, FLU, PX4 order.
REFERENCE_ROTORS_FLU = {
    0: [(0.17151, -0.20523, 0.09056), (-0.15831, 0.20523, 0.09056),
        (0.17151, 0.20523, 0.09056), (-0.15831, -0.20523, 0.09056)],
    60: [(0.17151, -0.19711, -0.06263), (-0.15831, 0.19711, -0.06263),
         (0.17151, 0.19711, -0.06263), (-0.15831, -0.19711, -0.06263)],
    90: [(0.17151, -0.13806, -0.11573), (-0.15831, 0.13806, -0.11573),
         (0.17151, 0.13806, -0.11573), (-0.15831, -0.13806, -0.11573)],
}
REFERENCE_INERTIA_NED_TILT0 = np.array([0.202, 0.090, 0.274])
CRITICAL_TILT_DEG = 61.4


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model(default_vehicle(), spawn_height=2.0)


@pytest.fixture(scope="module")
def index(model: mujoco.MjModel) -> ModelIndex:
    return ModelIndex.of(model)


def _hovering(model, index, commands):
    data = mujoco.MjData(model)
    set_motor_state(data, index, commands)
    data.ctrl[:4] = commands
    mujoco.mj_forward(model, data)
    return data


def test_total_mass_is_reference(model):
    assert float(np.sum(model.body_mass)) == pytest.approx(5.488, abs=1e-9)


def test_composite_inertia_within_10_percent_of_reference(model):
    inertia = composite_inertia(model, 0.0)
    # Diagonal entries are the same in NED/FRD and ENU/FLU axes.
    np.testing.assert_allclose(np.diag(inertia), REFERENCE_INERTIA_NED_TILT0, rtol=0.10)


@pytest.mark.parametrize("tilt_deg", [0, 60, 90])
def test_rotor_sites_within_5_mm_of_reference(model, index, tilt_deg):
    data = mujoco.MjData(model)
    set_tilt(model, data, index, math.radians(tilt_deg))
    mujoco.mj_forward(model, data)
    base = data.xpos[index.base_body]
    sites = np.array([data.site_xpos[s] - base for s in index.rotor_sites])
    np.testing.assert_allclose(sites, REFERENCE_ROTORS_FLU[tilt_deg], atol=0.005)


def test_static_trim_matches_reference_split(model):
    trim = static_hover_trim(model)
    np.testing.assert_allclose(trim, [0.469, 0.487, 0.469, 0.487], atol=0.002)
    assert trim.mean() == pytest.approx(0.478, abs=0.001)


def test_hover_with_static_trim_holds_altitude_for_2_s(model, index):
    data = _hovering(model, index, static_hover_trim(model))
    start = data.qpos[2]
    for _ in range(round(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert abs(data.qpos[2] - start) < 0.05


def test_equal_commands_pitch_the_vehicle(model, index):
    data = _hovering(model, index, np.full(4, 0.478))
    for _ in range(round(0.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    pitch_rate = data.qvel[index.root_qvel.start + 4]
    # The COM sits 3 mm behind the rotors' centre: equal thrust pitches the nose up
    # (negative rate about body y, FLU).
    assert pitch_rate < -0.1


def _vertical_com_acceleration(model, index, tilt_deg: float) -> float:
    data = mujoco.MjData(model)
    set_tilt(model, data, index, math.radians(tilt_deg))
    set_motor_state(data, index, np.ones(4))
    data.ctrl[:4] = 1.0
    mujoco.mj_forward(model, data)
    mujoco.mj_subtreeVel(model, data)
    start = data.subtree_linvel[index.base_body][2]
    steps = 4
    for _ in range(steps):
        mujoco.mj_step(model, data)
    mujoco.mj_subtreeVel(model, data)
    return (data.subtree_linvel[index.base_body][2] - start) / (steps * model.opt.timestep)


def test_critical_tilt_brackets_reference(model, index):
    assert _vertical_com_acceleration(model, index, 55.0) > 0.0
    assert _vertical_com_acceleration(model, index, 65.0) < 0.0
    # The zero crossing lies within a degree of arccos(m g / 4 c_T).
    assert _vertical_com_acceleration(model, index, CRITICAL_TILT_DEG - 1.0) > 0.0
    assert _vertical_com_acceleration(model, index, CRITICAL_TILT_DEG + 1.0) < 0.0


def test_motor_lag_reaches_63_percent_after_one_time_constant(model, index):
    vehicle = default_vehicle()
    data = mujoco.MjData(model)
    data.ctrl[0] = 1.0
    for _ in range(round(vehicle.rotors.time_constant / model.opt.timestep)):
        mujoco.mj_step(model, data)
    thrust = data.actuator_force[index.motor_actuators[0]]
    expected = (1 - math.exp(-1)) * vehicle.rotors.thrust_coefficient[0]
    assert thrust == pytest.approx(expected, rel=0.05)


def test_tilt_rate_command_integrates_to_quarter_turn_in_2_s_and_stays_in_range(model, index):
    data = _hovering(model, index, static_hover_trim(model))
    data.ctrl[4] = 1.0
    angles = []
    for _ in range(round(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        angles.append([data.qpos[a] for a in index.tilt_qpos])
    assert data.qpos[index.tilt_qpos[0]] == pytest.approx(math.pi / 4, rel=0.05)
    for _ in range(round(6.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        angles.append([data.qpos[a] for a in index.tilt_qpos])
    data.ctrl[4] = -1.0
    for _ in range(round(6.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        angles.append([data.qpos[a] for a in index.tilt_qpos])
    angles = np.array(angles)
    # 1 mrad allows for the soft joint limit's numerical penetration.
    assert angles.min() >= -1e-3
    assert angles.max() <= math.pi / 2 + 1e-3
    assert angles.max() == pytest.approx(math.pi / 2, abs=0.02)
    # The equality constraint keeps both arms together.
    assert np.max(np.abs(angles[:, 0] - angles[:, 1])) < 1e-3


def test_motors_1_and_2_alone_spin_the_body_clockwise(model, index):
    data = _hovering(model, index, np.array([0.5, 0.5, 0.0, 0.0]))
    for _ in range(round(0.1 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    yaw_rate = data.qvel[index.root_qvel.start + 5]
    assert yaw_rate < -0.01


def test_robot_settles_on_its_four_wheels_at_full_tilt():
    vehicle = default_vehicle()
    model = load_model(vehicle, spawn_height=0.4)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, math.pi / 2)
    for _ in range(round(3.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert np.linalg.norm(data.qvel) < 1e-3
    for address in index.wheel_contact:
        assert data.sensordata[address] > 0  # every wheel touches the ground
    assert data.sensordata[index.base_contact] == 0  # the base does not
    up = data.xmat[index.base_body].reshape(3, 3)[:, 2]
    assert up[2] > 0.999  # level on its wheels
    # Base COM height = wheel radius - rotor z offset at 90 deg (0.125 + 0.11573).
    assert data.qpos[2] == pytest.approx(0.125 + 0.11573, abs=0.005)


def test_the_written_mjcf_loads_in_plain_mujoco(tmp_path):
    from atmo_deploy.vehicle import build_mjcf

    path = tmp_path / "atmo.xml"
    path.write_text(build_mjcf(default_vehicle()))
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nu == 5
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(model.nu)]
    assert names == ["motor1", "motor2", "motor3", "motor4", "tilt"]
    for body in ("base_link", "arml", "armr"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body) >= 0
    for joint in ("base_to_arml", "base_to_armr"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint) >= 0
