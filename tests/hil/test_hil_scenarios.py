"""Scenario faults change the flight as physics says: a push displaces the hovering vehicle
along the push and the controller brings it back; the paper's rotor-efficiency failure makes
the controller redistribute thrust (u_i x efficiency_i back at the trim)."""

import math

import numpy as np
import yaml
from hil_harness import HOLD_MODE, Client, running_emulator

from atmo_deploy.vehicle import load_model, load_vehicle, static_hover_trim

PUSH_AT_S = 10.0
FAIL_AT_S = 16.0
END_S = 22.0
EFFICIENCY = [0.8, 0.9, 0.85, 1.1]


def test_push_and_rotor_failure_change_the_trajectory(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({
        "seed": 5,
        "pushes": [{"time": PUSH_AT_S, "duration": 0.3, "force": [20.0, 0.0, 0.0],
                    "frame": "world_ned"}],
        "rotor_faults": [{"time": FAIL_AT_S, "efficiency": EFFICIENCY}],
    }))
    samples: list[tuple[float, float, float, float]] = []
    outputs: list[tuple[float, list[float]]] = []
    with running_emulator("--scenario", str(scenario), speed=4.0) as hil:
        client = Client(hil.port)
        try:
            client.wait_ready()
            assert client.command(400, 1.0, math.nan) == 0
            assert client.command(22, *[math.nan] * 7) == 0
            client.wait_for("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE, timeout=20)
            assert client.vehicle_time_us < (PUSH_AT_S - 2.0) * 1e6, "took off too late"

            def record(message) -> None:
                t = client.vehicle_time_us * 1e-6
                if message.get_type() == "LOCAL_POSITION_NED":
                    samples.append((t, message.x, message.y, message.z))
                elif message.get_type() == "ACTUATOR_OUTPUT_STATUS":
                    outputs.append((message.time_usec * 1e-6, list(message.actuator[:4])))

            client.run_for_vehicle_time(END_S - client.vehicle_time_us * 1e-6, record)
        finally:
            client.close()
    track = np.array(samples)
    t = track[:, 0]
    hold = track[(t > PUSH_AT_S - 1.5) & (t < PUSH_AT_S), 1:].mean(axis=0)
    after_push = track[(t >= PUSH_AT_S) & (t < PUSH_AT_S + 2.0), 1:] - hold
    # pushed north (NED x): the largest excursion is northwards and much larger than east/down
    north_peak = after_push[:, 0].max()
    assert north_peak > 0.15, north_peak
    assert np.abs(after_push[:, 1]).max() < 0.3 * north_peak
    recovered = track[(t > PUSH_AT_S + 4.5) & (t < FAIL_AT_S), 1:] - hold
    assert np.linalg.norm(recovered, axis=1).max() < 0.10

    commands = np.array([u for (tu, u) in outputs if FAIL_AT_S - 2.0 < tu < FAIL_AT_S])
    failed = np.array([u for (tu, u) in outputs if tu > END_S - 2.0])
    trim = static_hover_trim(load_model(load_vehicle(None)), 0.0)
    np.testing.assert_allclose(commands.mean(axis=0), trim, rtol=0.04)
    # after the failure each motor works harder in proportion to its lost efficiency
    np.testing.assert_allclose(failed.mean(axis=0) * EFFICIENCY, trim, rtol=0.05)
    assert np.argmax(failed.mean(axis=0)) == 0 and np.argmin(failed.mean(axis=0)) == 3
    # the failure disturbs the hover, and the vehicle still holds afterwards
    during = track[(t >= FAIL_AT_S) & (t < FAIL_AT_S + 2.0), 1:] - hold
    late = track[t > END_S - 2.0, 1:] - hold
    assert np.linalg.norm(during, axis=1).max() > 0.01
    assert np.linalg.norm(late, axis=1).max() < 0.10
