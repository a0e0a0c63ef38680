"""mj_step throughput of the generated ATMO model, one thread, in flight and on the ground.

Baseline measured in the same run: a single free-floating box (the cheapest free-joint model),
so the ratio says how much ATMO's arms, equality, tendon and contacts cost on this machine.
"""

from __future__ import annotations

import math
import statistics
import time

import mujoco

from atmo_deploy.vehicle import (
    ModelIndex,
    default_vehicle,
    load_model,
    set_motor_state,
    set_tilt,
    static_hover_trim,
)

STEPS = 20_000
REPEATS = 5
BOX_XML = """<mujoco><worldbody><body pos="0 0 10"><freejoint/>
<geom type="box" size="0.1 0.1 0.1" mass="5"/></body></worldbody></mujoco>"""


def _steps_per_second(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    rates = []
    for _ in range(REPEATS):
        state = mujoco.MjData(model)
        mujoco.mj_copyData(state, model, data)
        started = time.perf_counter()
        mujoco.mj_step(model, state, nstep=STEPS)
        rates.append(STEPS / (time.perf_counter() - started))
    return statistics.median(rates)


def _flight() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = load_model(default_vehicle(), spawn_height=50.0)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    trim = static_hover_trim(model)
    set_motor_state(data, index, trim)
    data.ctrl[:4] = trim
    return model, data


def _ground() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = load_model(default_vehicle(), spawn_height=0.3)
    index = ModelIndex.of(model)
    data = mujoco.MjData(model)
    set_tilt(model, data, index, math.pi / 2)
    mujoco.mj_step(model, data, nstep=1000)  # settle on the wheels
    return model, data


def run() -> list[dict]:
    """Median steps/s over repeats, and the ratio to the box baseline."""
    box = mujoco.MjModel.from_xml_string(BOX_XML)
    baseline = _steps_per_second(box, mujoco.MjData(box))
    rows = [{"area": "vehicle", "metric": "mj_step baseline (free box)", "value": baseline,
             "unit": "steps/s", "note": f"median of {REPEATS} x {STEPS} steps, 1 thread"}]
    timestep = default_vehicle().simulation.timestep
    for scenario, (model, data) in (("flight", _flight()), ("ground, 4 wheels", _ground())):
        rate = _steps_per_second(model, data)
        rows.append({"area": "vehicle", "metric": f"mj_step ATMO, {scenario}", "value": rate,
                     "unit": "steps/s",
                     "note": f"{rate * timestep:.0f}x real time at dt {timestep} s; "
                             f"{rate / baseline:.2f} of baseline; ncon {data.ncon}"})
    return rows
