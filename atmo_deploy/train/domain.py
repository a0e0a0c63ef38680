"""Domain randomisation ranges and their sampling.

The ranges come from ``randomization.yaml`` (written by ``atmo-sysid``, read by
:mod:`atmo_deploy.sysid.randomization`) or from that module's defaults around a vehicle
(the paper's c_T and c_M +/-20 %, tilt rate limit +/-20 %, T_m U(0.10, 0.20) s, and a latency
range of 0-40 ms around the vehicle's 20 ms). Each environment draws one value of each per
episode (optionally c_T and c_M per rotor); the latency is rounded to whole control steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import NUM_ROTORS, Vehicle

PARAMETERS = ("thrust_coefficient", "moment_coefficient", "motor_time_constant",
              "observation_delay", "tilt_rate_limit")


@dataclass(frozen=True)
class ParameterRange:
    """A uniform range around a nominal value (the parameter's unit)."""

    nominal: float
    low: float
    high: float

    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform draws of ``shape``."""
        return rng.uniform(self.low, self.high, size=shape)


@dataclass(frozen=True)
class DomainRanges:
    """Ranges of every randomised parameter.

    Attributes:
        thrust_coefficient: c_T (N at full command, per rotor mean).
        moment_coefficient: c_M (m).
        motor_time_constant: T_m (s).
        observation_delay: state latency (s).
        tilt_rate_limit: tilt rate limit (rad/s).
    """

    thrust_coefficient: ParameterRange
    moment_coefficient: ParameterRange
    motor_time_constant: ParameterRange
    observation_delay: ParameterRange
    tilt_rate_limit: ParameterRange

    def to_dict(self) -> dict[str, dict[str, float]]:
        """Plain data for the bundle metadata."""
        return {name: {"nominal": getattr(self, name).nominal, "low": getattr(self, name).low,
                       "high": getattr(self, name).high} for name in PARAMETERS}


def default_ranges(vehicle: Vehicle) -> DomainRanges:
    """The default randomisation around ``vehicle`` (``atmo-sysid``'s paper defaults)."""
    from atmo_deploy.sysid.randomization import default_randomization

    return ranges_from_randomization(default_randomization(vehicle))


def _field(entry: Any, key: str) -> float:
    value = entry.get(key) if isinstance(entry, dict) else getattr(entry, key, None)
    if value is None:
        raise AtmoError(f"randomization entry lacks {key!r}")
    return float(value)


def ranges_from_randomization(randomization: Any) -> DomainRanges:
    """Convert a loaded ``atmo-randomization/1`` object (``parameters`` of name -> entry with
    ``nominal``, ``low``, ``high``) into :class:`DomainRanges`."""
    parameters = getattr(randomization, "parameters", None)
    if parameters is None and isinstance(randomization, dict):
        parameters = randomization.get("parameters")
    if not parameters:
        raise AtmoError("randomization has no parameters")
    ranges = {}
    for name in PARAMETERS:
        if name not in parameters:
            raise AtmoError(f"randomization lacks parameter {name!r}")
        entry = parameters[name]
        low, high = _field(entry, "low"), _field(entry, "high")
        if not low <= high:
            raise AtmoError(f"randomization {name}: low {low} > high {high}")
        ranges[name] = ParameterRange(_field(entry, "nominal"), low, high)
    return DomainRanges(**ranges)


def nominal_ranges(ranges: DomainRanges) -> DomainRanges:
    """The same parameters collapsed to their nominal values (no randomisation)."""
    def fixed(r: ParameterRange) -> ParameterRange:
        return ParameterRange(r.nominal, r.nominal, r.nominal)
    return DomainRanges(**{name: fixed(getattr(ranges, name)) for name in PARAMETERS})


@dataclass
class DomainSample:
    """Per-environment physical parameters, arrays with a leading axis of n.

    Attributes:
        thrust_coefficient: (n, 4) thrust at full command per rotor, efficiency included (N).
        moment_coefficient: (n, 4) reaction torque per unit thrust (m).
        motor_time_constant: (n,) T_m (s).
        tilt_rate_limit: (n,) tilt rate limit (rad/s).
        delay_steps: (n,) observation delay in control steps.
    """

    thrust_coefficient: np.ndarray
    moment_coefficient: np.ndarray
    motor_time_constant: np.ndarray
    tilt_rate_limit: np.ndarray
    delay_steps: np.ndarray


def sample_domain(rng: np.random.Generator, ranges: DomainRanges, vehicle: Vehicle, n: int,
                  per_rotor: bool, control_period: float, max_delay_steps: int) -> DomainSample:
    """Draw n environments' parameters.

    c_T and c_M are drawn in absolute units and spread over the rotors in the proportions of
    the vehicle's per-rotor values; rotor efficiencies multiply the thrust.
    """
    shape = (n, NUM_ROTORS) if per_rotor else (n, 1)
    thrust = np.asarray(vehicle.rotors.thrust_coefficient, dtype=float)
    moment = np.asarray(vehicle.rotors.moment_coefficient, dtype=float)
    ct_scale = ranges.thrust_coefficient.sample(rng, shape) / thrust.mean()
    cm_scale = ranges.moment_coefficient.sample(rng, shape) / moment.mean()
    delay_s = ranges.observation_delay.sample(rng, (n,))
    delay = np.clip(np.rint(delay_s / control_period), 0, max_delay_steps).astype(int)
    return DomainSample(
        thrust_coefficient=np.broadcast_to(
            ct_scale * vehicle.effective_thrust_coefficient, (n, NUM_ROTORS)).copy(),
        moment_coefficient=np.broadcast_to(
            cm_scale * moment, (n, NUM_ROTORS)).copy(),
        motor_time_constant=ranges.motor_time_constant.sample(rng, (n,)),
        tilt_rate_limit=ranges.tilt_rate_limit.sample(rng, (n,)),
        delay_steps=delay,
    )
