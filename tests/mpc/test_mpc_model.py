"""The MPC's prediction model against atmo-robot.md (sections 2 and 7) and against MuJoCo."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from atmo_deploy.control import VehicleState
from atmo_deploy.frames import (
    euler_zyx_to_quat,
    frd_to_flu,
    inertia_frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
)
from atmo_deploy.mpc import PredictionModel, mpc_state
from atmo_deploy.vehicle import (
    ModelIndex,
    composite_com,
    composite_inertia,
    load_model,
    load_vehicle,
    set_base_pose,
    set_motor_state,
    set_tilt,
    static_hover_trim,
)

C_T = 28.15  # N, atmo-robot.md section 4

# atmo-robot.md section 7, S rows per motor at zero attitude, per c_T: world force | body moment.
S_ROWS_TILT_0 = np.array([
    [0, 0, -1, -0.20523, 0.17151, 0.018],
    [0, 0, -1, 0.20523, -0.15831, 0.018],
    [0, 0, -1, 0.20523, 0.17151, -0.018],
    [0, 0, -1, -0.20523, -0.15831, -0.018],
])
S_ROW_M1_TILT_60 = np.array([0, 0.866, -0.5, -0.15279, 0.07017, 0.15753])

# atmo-robot.md section 2: composite COM rel. base COM (FLU) and inertia about it (NED/FRD).
COMPOSITE = {  # tilt deg: (com z FLU, Ixx, Iyy, Izz, Ixz FRD)
    0: (0.0271, 0.2020, 0.0904, 0.2735, 8.3e-4),
    45: (-0.0451, 0.1651, 0.1015, 0.2256, -2.1e-4),
    60: (-0.0634, 0.1369, 0.1132, 0.1857, -4.7e-4),
    90: (-0.0838, 0.0812, 0.1296, 0.1135, -7.5e-4),
}

# Agreement with MuJoCo over 0.5 s of flight (measured worst cases at tilt 0/30/60 deg in
# brackets): MuJoCo integrates with semi-implicit Euler at 5 ms and its arms sit on a stiff but
# compliant servo (about 3 mrad of deflection at 60 deg), the model is a rigid body under RK4.
TOL_POSITION_M = 0.01  # [3.5e-3]
TOL_ATTITUDE_RAD = 0.01  # [3.2e-3]
TOL_VELOCITY_M_S = 0.04  # [2.2e-2]
TOL_RATES_RAD_S = 0.02  # [7.1e-3]


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


@pytest.fixture(scope="module")
def fine_model(vehicle):
    return PredictionModel(vehicle, interval_s=vehicle.simulation.timestep)


def test_s_matrix_rows_match_reference(fine_model):
    rows_0 = np.asarray(fine_model.wrench(0.0)).T / C_T
    np.testing.assert_allclose(rows_0, S_ROWS_TILT_0, atol=2e-5)
    rows_60 = np.asarray(fine_model.wrench(np.radians(60.0))).T / C_T
    np.testing.assert_allclose(rows_60[0], S_ROW_M1_TILT_60, atol=5e-5)  # table: 3-5 digits


@pytest.mark.parametrize("tilt_deg", sorted(COMPOSITE))
def test_composite_body_matches_reference_and_mujoco(vehicle, fine_model, tilt_deg):
    tilt = np.radians(tilt_deg)
    mass, com_frd, inertia_frd = fine_model.composite(tilt)
    com_z, ixx, iyy, izz, ixz = COMPOSITE[tilt_deg]
    assert mass == pytest.approx(5.488)
    assert frd_to_flu(com_frd)[2] == pytest.approx(com_z, abs=1e-4)
    np.testing.assert_allclose(np.diag(inertia_frd), [ixx, iyy, izz], atol=1e-4)
    assert inertia_frd[0, 2] == pytest.approx(ixz, abs=1e-5)
    model = load_model(vehicle)
    np.testing.assert_allclose(inertia_frd_to_flu(inertia_frd), composite_inertia(model, tilt),
                               atol=1e-9)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, tilt)
    mujoco.mj_forward(model, data)
    offset = composite_com(model, data, index) - data.xpos[index.base_body]
    np.testing.assert_allclose(frd_to_flu(com_frd), offset, atol=1e-9)


def _fly_both(vehicle, prediction: PredictionModel, tilt_rad: float) -> np.ndarray:
    """Absolute errors (100, nx) between MuJoCo and the model over 0.5 s, same inputs.

    Without ``prediction``'s motor lag, MuJoCo's motor filters are set to the command before
    every step, so its thrust is c_T u as in the model (which then assumes instantaneous
    motors); with it, both start from the same filter state and MuJoCo's filter runs. The tilt
    servo holds the tilt.
    """
    model = load_model(vehicle, spawn_height=5.0)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, tilt_rad)
    x = np.array([0.1, -0.2, -5.0, 0.3, 0.1, -0.15, 0.4, -0.3, 0.2, 0.3, -0.2, 0.4])
    quat = quat_ned_frd_to_enu_flu(euler_zyx_to_quat(x[5], x[4], x[3]))
    set_base_pose(data, index, ned_to_enu(x[:3]), quat)
    data.qvel[index.root_qvel] = np.concatenate([ned_to_enu(x[6:9]), frd_to_flu(x[9:12])])
    trim = static_hover_trim(model, min(tilt_rad, 0.9))
    lag = prediction.nx > 12
    if lag:
        set_motor_state(data, index, trim)
        x = np.concatenate([x, trim])
    errors = []
    for k in range(100):
        t = k * model.opt.timestep
        u = np.clip(trim + 0.15 * np.sin(2 * np.pi * t * np.array([1.0, 1.5, 2.0, 2.5])), 0, 1)
        if not lag:
            set_motor_state(data, index, u)
        data.ctrl[list(index.motor_actuators)] = u
        data.ctrl[index.tilt_actuator] = 0.0
        mujoco.mj_step(model, data)
        x = np.asarray(prediction.step(x, u, tilt_rad)).ravel()
        qpos, qvel = data.qpos[index.root_qpos], data.qvel[index.root_qvel]
        measured = mpc_state(VehicleState(
            time_s=data.time, position_enu=qpos[:3], quat_enu_flu=qpos[3:], velocity_enu=qvel[:3],
            rates_flu=qvel[3:], tilt_rad=tilt_rad))
        if lag:
            measured = np.concatenate([measured, data.act[list(index.motor_act)]])
        errors.append(np.abs(measured - x))
    return np.array(errors)


def _within_tolerance(errors: np.ndarray) -> bool:
    return bool(errors[:, 0:3].max() < TOL_POSITION_M and errors[:, 3:6].max() < TOL_ATTITUDE_RAD
                and errors[:, 6:9].max() < TOL_VELOCITY_M_S
                and errors[:, 9:12].max() < TOL_RATES_RAD_S)


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 60.0])
def test_prediction_matches_mujoco_in_flight(vehicle, fine_model, tilt_deg):
    errors = _fly_both(vehicle, fine_model, np.radians(tilt_deg))
    assert _within_tolerance(errors), errors.max(axis=0)


@pytest.mark.parametrize("tilt_deg", [0.0, 60.0])
def test_prediction_with_motor_lag_matches_mujoco(vehicle, tilt_deg):
    """The optional lag model (``motor_lag``) against MuJoCo's filterexact motors, T_m 0.15 s."""
    lagged = PredictionModel(vehicle, interval_s=vehicle.simulation.timestep, motor_lag=True)
    errors = _fly_both(vehicle, lagged, np.radians(tilt_deg))
    assert _within_tolerance(errors), errors.max(axis=0)
    # MuJoCo's exact filter and RK4 on the same lag under a held command (measured 8e-10).
    assert errors[:, 12:].max() < 1e-6


def test_comparison_detects_a_wrong_model(vehicle):
    """The tolerances are tight enough to catch arms 20 % too heavy in the model."""
    heavy = vehicle.replace(mass={"arm_mass": vehicle.mass.arm_mass * 1.2})
    wrong = PredictionModel(heavy, interval_s=vehicle.simulation.timestep)
    assert not _within_tolerance(_fly_both(vehicle, wrong, np.radians(30.0)))


def test_shooting_interval_integrator_tracks_fine_integration(vehicle, fine_model):
    """The OCP's one RK4 step per 0.1 s stays close to 5 ms RK4 over the first 0.5 s."""
    coarse = PredictionModel(vehicle, interval_s=0.1)
    tilt = np.radians(40.0)
    x_fine = x_coarse = np.array([0, 0, -1.0, 0.2, 0.05, -0.05, 0.3, 0, 0.5, 0.2, -0.3, 0.1])
    for k in range(5):
        u = np.full(4, coarse.hover_command(tilt)) + 0.05 * np.array([1, -1, 1, -1]) * (-1) ** k
        x_coarse = np.asarray(coarse.step(x_coarse, u, tilt)).ravel()
        for _ in range(20):
            x_fine = np.asarray(fine_model.step(x_fine, u, tilt)).ravel()
    np.testing.assert_allclose(x_coarse, x_fine, atol=2e-3)


def test_linearisation_is_the_jacobian_of_the_step(vehicle):
    model = PredictionModel(vehicle, interval_s=0.1)
    x = np.array([0.1, 0.2, -1.0, 0.3, 0.1, -0.2, 0.3, -0.1, 0.5, 0.2, -0.3, 0.1])
    u = np.array([0.5, 0.4, 0.6, 0.45])
    _, a, b = (np.asarray(m) for m in model.linearised(x, u, 0.7))
    eps = 1e-6
    for i in range(12):
        dx = np.zeros(12)
        dx[i] = eps
        column = (np.asarray(model.step(x + dx, u, 0.7)) - np.asarray(model.step(x - dx, u, 0.7)))
        np.testing.assert_allclose(a[:, i], column.ravel() / (2 * eps), atol=1e-6)
    du = np.zeros(4)
    du[2] = eps
    column = np.asarray(model.step(x, u + du, 0.7)) - np.asarray(model.step(x, u - du, 0.7))
    np.testing.assert_allclose(b[:, 2], column.ravel() / (2 * eps), atol=1e-6)


@pytest.mark.parametrize("tilt_deg", [0.0, 55.0, 90.0])
def test_wheel_clearance_matches_mujoco_wheel_geoms(vehicle, fine_model, tilt_deg):
    model = load_model(vehicle, spawn_height=1.0)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    tilt = np.radians(tilt_deg)
    set_tilt(model, data, index, tilt)
    quat = euler_zyx_to_quat(0.1, -0.05, 0.0)  # FLU in ENU; small roll and pitch
    set_base_pose(data, index, np.array([0.0, 0.0, 1.0]), quat)
    mujoco.mj_forward(model, data)
    lowest = np.inf
    angles = np.linspace(0.0, 2 * np.pi, 721)
    for name in ("wheel1", "wheel2", "wheel3", "wheel4"):
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        radius, half_width = model.geom_size[geom][:2]
        rotation = data.geom_xmat[geom].reshape(3, 3)
        for face in (-1.0, 1.0):
            centre = data.geom_xpos[geom] + face * half_width * rotation[:, 2]
            rim = centre[2] + radius * (rotation[2, 0] * np.cos(angles)
                                        + rotation[2, 1] * np.sin(angles))
            lowest = min(lowest, rim.min())
    state = mpc_state(VehicleState(time_s=0.0, position_enu=np.array([0.0, 0.0, 1.0]),
                                   quat_enu_flu=quat, velocity_enu=np.zeros(3),
                                   rates_flu=np.zeros(3), tilt_rad=tilt))
    assert fine_model.wheel_clearance(state, tilt) == pytest.approx(lowest, abs=1e-4)


def test_compiled_linearisation_equals_the_virtual_machine(vehicle):
    compiled = PredictionModel(vehicle, interval_s=0.1, compile_linearisation=True)
    assert compiled.compiled
    plain = PredictionModel(vehicle, interval_s=0.1)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x, u, tilt = rng.normal(size=12) * 0.3, rng.uniform(0, 1, 4), rng.uniform(0, 1.5)
        for a, b in zip(compiled.linearised(x, u, tilt), plain.linearised(x, u, tilt), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)


def test_missing_compiler_falls_back_with_a_warning(vehicle, monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.warns(RuntimeWarning, match="not compiled"):
        model = PredictionModel(vehicle, interval_s=0.1, compile_linearisation=True)
    assert not model.compiled
    x_next, _, _ = model.linearised(np.zeros(12), np.full(4, 0.5), 0.0)
    assert np.all(np.isfinite(np.asarray(x_next)))
