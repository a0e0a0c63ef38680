"""Disturbance models: the force and moment pushed on ATMO's base, one code path for training
(:class:`atmo_deploy.train.env.AtmoEnv`), evaluation (:mod:`atmo_deploy.train.evaluate`) and
the policy benchmark (:mod:`atmo_deploy.bench.runners`, through the evaluator).

A model is at most one *pulse* (a window per episode in which a force and a moment act), at
most one *white* component (a fresh force and moment every control step) and at most one *bias*
(a force and a moment drawn at the episode's start and held for the whole episode). All act on
the
base body at its COM, fixed in the body frame (FLU), and are held for whole 20 ms control
steps: a pulse is on during a step when the step's start time lies in [t*, t* + T*).
Force unit c_T (one rotor's nominal thrust at full command, 28.15 N for ATMO), moment unit
c_T c_M (0.507 N m).

Named models (``EnvConfig.disturbance``; combine with ``+``, e.g. ``released-head+white``):

- ``paper`` (the paper's text; the default): t* ~ U(0, 4 s), T* ~ U(0, 0.2 s),
  |F| ~ U(0, 0.2 c_T) and |M| ~ U(0, 0.2 c_T c_M) along uniform random body directions, one
  draw per episode (``EnvConfig.push_*`` hold these numbers).
- ``released-2db3e793`` (atmo-robot.md 6.7 and 10 #4; the environment of the policy the paper
  benchmarked): t* ~ U(0, 4 s), T* ~ U(0, 1.0 s); F = s sign(n), s ~ N(0, 0.2 c_T) one scalar
  for all environments, n ~ N(0, I_3) per environment (a cube diagonal, |F| = sqrt(3) |s|);
  M likewise with σ 0.2 c_T c_M; redrawn every control step inside the window.
- ``released-head`` (atmo-robot.md 6.7, HEAD 7a540b67): as above with t* ~ U(0, 2.5 s),
  T* ~ U(0, 0.2 s) and s ~ N(0, 2.0 c_T) (56.3 N); M unchanged.
- ``white`` (atmo-robot.md 8, the released benchmark's "white" mode): every control step, each
  body component of F ~ U(-0.8 c_T, 0.8 c_T) (4 c_T x 0.2 = 22.5 N) and of
  M ~ U(-0.8 c_T c_M, 0.8 c_T c_M).
- ``bias`` (ours, not in the paper or the released code: the hypothesis that a *persistent*
  torque teaches the correction an asymmetric rotor needs, issue 14): per episode, each body
  component of F ~ U(-0.05 c_T, 0.05 c_T) (1.4 N), of the roll and pitch moments
  ~ U(-1.6 c_T c_M, 1.6 c_T c_M) (0.81 N m: what a 1.5 cm COM offset makes at ATMO's 54 N
  weight) and of the yaw moment ~ U(-0.1 c_T c_M, 0.1 c_T c_M), held for the
  whole episode: a centre-of-mass offset or trim error, not a per-rotor change.
- ``none``: nothing.

The released code redraws the push of *all* environments whenever *any* environment resets;
with 4096 environments and 250-step episodes that is about every step, which the ``redraw``
flag approximates as "every control step" (independent of the number of environments). Its
σ_M is 4 c_T c_M x 0.05 at both commits.

Every model produces the benchmark's push grid as a special case: :meth:`DisturbanceModel.given`
keeps the pulse, switches redraw, white noise and bias off, and the episodes' pulses are then set
explicitly (the grid's constant force from 0.5 s for 0.1 s), applied by the same
:meth:`Disturbance.wrench_flu`. :func:`documented_statistics` gives each model's mean, σ and
duty, which the tests measure on a batch of environments.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from atmo_deploy.errors import AtmoError

LAWS = ("uniform", "gaussian-sign")


@dataclass(frozen=True)
class Pulse:
    """One disturbance window per episode.

    Attributes:
        start_max_s: window start t* ~ U(0, start_max_s) (s, episode time).
        duration_max_s: window length T* ~ U(0, duration_max_s) (s).
        force_ct: force scale (c_T): the upper bound of |F| (``uniform``) or σ of the
            scalar s (``gaussian-sign``).
        moment_ct_cm: moment scale (c_T c_M), same meaning.
        law: ``uniform`` (|F| ~ U(0, scale) along a uniform random body direction) or
            ``gaussian-sign`` (F = s sign(n), s ~ N(0, scale), n ~ N(0, I_3): the released code).
        shared: one scalar s (or magnitude) for every environment drawn together (released).
        redraw: draw force and moment anew every control step inside the window (released).
    """

    start_max_s: float
    duration_max_s: float
    force_ct: float
    moment_ct_cm: float
    law: str = "uniform"
    shared: bool = False
    redraw: bool = False

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise AtmoError(f"pulse law {self.law!r}: expected one of {', '.join(LAWS)}")


@dataclass(frozen=True)
class White:
    """Per-step noise: every control step each body component of F ~ U(-force_ct, force_ct)
    c_T and of M ~ U(-moment_ct_cm, moment_ct_cm) c_T c_M."""

    force_ct: float
    moment_ct_cm: float


@dataclass(frozen=True)
class Bias:
    """A constant wrench per episode, drawn when it starts: each body component of
    F ~ U(-force_ct, force_ct) c_T, of the roll and pitch moments ~ U(-moment_ct_cm,
    moment_ct_cm) c_T c_M and of the yaw moment ~ U(-yaw_moment_ct_cm, yaw_moment_ct_cm)."""

    force_ct: float
    moment_ct_cm: float
    yaw_moment_ct_cm: float


@dataclass(frozen=True)
class DisturbanceModel:
    """A named disturbance: an optional pulse, white noise and bias (summed)."""

    name: str
    pulse: Pulse | None = None
    white: White | None = None
    bias: Bias | None = None

    def given(self) -> DisturbanceModel:
        """The special case of explicitly given pulses (the benchmark grid): the episodes'
        pulse values are set by the caller, nothing is redrawn, no white noise, no bias."""
        pulse = self.pulse or paper_pulse()
        return DisturbanceModel(f"{self.name} (given pulses)",
                                dataclasses.replace(pulse, redraw=False), None)


def paper_pulse(start_max_s: float = 4.0, duration_max_s: float = 0.2, force_ct: float = 0.2,
                moment_ct_cm: float = 0.2) -> Pulse:
    """The paper's push (defaults: its text); ``EnvConfig.push_*`` supply the numbers."""
    return Pulse(start_max_s, duration_max_s, force_ct, moment_ct_cm)


RELEASED_2DB3E793 = Pulse(start_max_s=4.0, duration_max_s=1.0, force_ct=0.2, moment_ct_cm=0.2,
                          law="gaussian-sign", shared=True, redraw=True)
RELEASED_HEAD = Pulse(start_max_s=2.5, duration_max_s=0.2, force_ct=2.0, moment_ct_cm=0.2,
                      law="gaussian-sign", shared=True, redraw=True)
WHITE = White(force_ct=0.8, moment_ct_cm=0.8)
BIAS = Bias(force_ct=0.05, moment_ct_cm=1.6, yaw_moment_ct_cm=0.1)
MODELS = ("paper", "released-2db3e793", "released-head", "white", "bias", "none")


def parse_model(name: str, paper: Pulse | None = None, bias_scale: float = 1.0
                ) -> DisturbanceModel:
    """The model ``name`` (names of :data:`MODELS` joined by ``+``); ``paper`` is the pulse the
    name ``paper`` stands for (default :func:`paper_pulse`), ``bias_scale`` multiplies every
    bound of :data:`BIAS`. AtmoError for unknown names or for two pulses, two white
    components or two biases."""
    bias_preset = Bias(BIAS.force_ct * bias_scale, BIAS.moment_ct_cm * bias_scale,
                       BIAS.yaw_moment_ct_cm * bias_scale)
    pulse: Pulse | None = None
    white: White | None = None
    bias: Bias | None = None
    for part in (p.strip() for p in name.split("+")):
        if part not in MODELS:
            raise AtmoError(f"unknown disturbance model {part!r} in {name!r}; known: "
                            f"{', '.join(MODELS)} (combine with +)")
        component = {"paper": paper or paper_pulse(), "released-2db3e793": RELEASED_2DB3E793,
                     "released-head": RELEASED_HEAD, "white": WHITE, "bias": bias_preset,
                     "none": None}[part]
        if isinstance(component, Pulse):
            if pulse is not None:
                raise AtmoError(f"disturbance {name!r}: at most one pulse model (paper, "
                                "released-*) can be combined with white")
            pulse = component
        elif isinstance(component, White):
            if white is not None:
                raise AtmoError(f"disturbance {name!r}: white given twice")
            white = component
        elif isinstance(component, Bias):
            if bias is not None:
                raise AtmoError(f"disturbance {name!r}: bias given twice")
            bias = component
    return DisturbanceModel(name, pulse, white, bias)


@dataclass
class Pulses:
    """Per-episode pulse values, arrays with a leading axis of n.

    Attributes:
        force_flu: (n, 3) force (N, body FLU).
        moment_flu: (n, 3) moment (N m, body FLU).
        start_s: (n,) window start (s, episode time).
        duration_s: (n,) window length (s; 0 = no pulse).
    """

    force_flu: np.ndarray
    moment_flu: np.ndarray
    start_s: np.ndarray
    duration_s: np.ndarray


def _directions(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class Disturbance:
    """The disturbance state of N environments: per-environment pulse and the current draws.

    Args:
        model: the model.
        num_envs: N.
        thrust_coefficient_n: the force unit c_T (N).
        moment_coefficient_m: c_M (m); the moment unit is c_T c_M (N m).
        episode_length_s: episode length (s), for the critic's normalised timing.
    """

    def __init__(self, model: DisturbanceModel, num_envs: int, thrust_coefficient_n: float,
                 moment_coefficient_m: float, episode_length_s: float) -> None:
        self.model = model
        self.num_envs = n = num_envs
        self.thrust_coefficient_n = thrust_coefficient_n
        self.moment_coefficient_m = moment_coefficient_m
        self.episode_length_s = episode_length_s
        self.pulses = Pulses(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n))
        self.white_force_flu = np.zeros((n, 3))
        self.white_moment_flu = np.zeros((n, 3))
        self.bias_force_flu = np.zeros((n, 3))
        self.bias_moment_flu = np.zeros((n, 3))
        self._bias_due = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------------ scales

    @property
    def force_scale_n(self) -> float:
        """Characteristic force (N): the pulse's scale, else the white amplitude (critic
        normalisation)."""
        model = self.model
        scale = (model.pulse.force_ct if model.pulse else model.white.force_ct if model.white
                 else model.bias.force_ct if model.bias else 0.0)
        return self._force_n(scale)

    @property
    def moment_scale_nm(self) -> float:
        """Characteristic moment (N m), as :attr:`force_scale_n`."""
        model = self.model
        scale = (model.pulse.moment_ct_cm if model.pulse else model.white.moment_ct_cm
                 if model.white else model.bias.moment_ct_cm if model.bias else 0.0)
        return self._moment_nm(scale)

    def _force_n(self, scale_ct: float) -> float:
        return scale_ct * self.thrust_coefficient_n

    def _moment_nm(self, scale_ct_cm: float) -> float:
        return scale_ct_cm * self.thrust_coefficient_n * self.moment_coefficient_m

    # ------------------------------------------------------------------------ episodes

    def _draw(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Pulse force (n, 3) N and moment (n, 3) N m, body FLU, from the pulse's law."""
        pulse = self.model.pulse
        force = self._force_n(pulse.force_ct)
        moment = self._moment_nm(pulse.moment_ct_cm)
        size = 1 if pulse.shared else n
        if pulse.law == "uniform":
            f = _directions(rng, n) * rng.uniform(0.0, force, (size, 1))
            m = _directions(rng, n) * rng.uniform(0.0, moment, (size, 1))
            return f, m
        f = np.sign(rng.normal(size=(n, 3))) * rng.normal(0.0, force, (size, 1))
        m = np.sign(rng.normal(size=(n, 3))) * rng.normal(0.0, moment, (size, 1))
        return f, m

    def sample(self, rng: np.random.Generator, n: int, enabled: bool = True) -> Pulses:
        """Draw the pulses of n new episodes (``enabled`` false: zero durations, nothing
        else changes, so the random stream is the same)."""
        pulse = self.model.pulse
        if pulse is None:
            return Pulses(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n))
        force, moment = self._draw(rng, n)
        start = rng.uniform(0.0, pulse.start_max_s, n)
        duration = rng.uniform(0.0, pulse.duration_max_s, n) if enabled else np.zeros(n)
        return Pulses(force, moment, start, duration)

    def reset(self, ids: np.ndarray, pulses: Pulses) -> None:
        """Start episodes in environments ``ids`` with ``pulses`` (one row each)."""
        for f in dataclasses.fields(Pulses):
            getattr(self.pulses, f.name)[ids] = getattr(pulses, f.name)
        self.white_force_flu[ids] = 0.0
        self.white_moment_flu[ids] = 0.0
        self._bias_due[ids] = self.model.bias is not None  # drawn at the episode's first step

    # ------------------------------------------------------------------------ steps

    def active(self, time_s: np.ndarray) -> np.ndarray:
        """(N,) the pulse acts during the control step that starts at episode time ``time_s``."""
        p = self.pulses
        return (time_s >= p.start_s) & (time_s < p.start_s + p.duration_s)

    def wrench_flu(self, rng: np.random.Generator, time_s: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Force (N, 3) N and moment (N, 3) N m, body FLU, for the control step that starts at
        episode time ``time_s`` (N,) s; draws the step's redraws and white noise."""
        n, model = self.num_envs, self.model
        active = self.active(time_s)
        if model.pulse is not None and model.pulse.redraw and active.any():
            force, moment = self._draw(rng, n)
            self.pulses.force_flu[active] = force[active]
            self.pulses.moment_flu[active] = moment[active]
        force = self.pulses.force_flu * active[:, None]
        moment = self.pulses.moment_flu * active[:, None]
        if model.white is not None:
            w = model.white
            self.white_force_flu = rng.uniform(-1.0, 1.0, (n, 3)) * self._force_n(w.force_ct)
            self.white_moment_flu = rng.uniform(-1.0, 1.0, (n, 3)) * self._moment_nm(
                w.moment_ct_cm)
            force = force + self.white_force_flu
            moment = moment + self.white_moment_flu
        if model.bias is not None:
            self._draw_bias(rng)
            force = force + self.bias_force_flu
            moment = moment + self.bias_moment_flu
        return force, moment

    def _draw_bias(self, rng: np.random.Generator) -> None:
        """The bias of the episodes that started since the last step (N, N m, body FLU)."""
        due = np.flatnonzero(self._bias_due)
        if due.size == 0:
            return
        bias = self.model.bias
        scale = np.array([bias.moment_ct_cm, bias.moment_ct_cm, bias.yaw_moment_ct_cm])
        self.bias_force_flu[due] = rng.uniform(-1.0, 1.0, (due.size, 3)) * self._force_n(
            bias.force_ct)
        self.bias_moment_flu[due] = rng.uniform(-1.0, 1.0, (due.size, 3)) * self._moment_nm(
            1.0) * scale
        self._bias_due[due] = False

    def privileged(self, ids: np.ndarray, time_s: np.ndarray) -> np.ndarray:
        """(n, 9) critic values for environments ``ids`` at episode time ``time_s`` (n,): the
        pulse's current force and moment plus the last white draw and the bias over their
        scales, t*/episode, T*/T*_max, and whether the pulse is on."""
        p = self.pulses
        start, duration = p.start_s[ids], p.duration_s[ids]
        active = (time_s >= start) & (time_s < start + duration)
        duration_max = self.model.pulse.duration_max_s if self.model.pulse else 0.0
        return np.column_stack([
            (p.force_flu[ids] + self.white_force_flu[ids]
             + self.bias_force_flu[ids]) / max(self.force_scale_n, 1e-9),
            (p.moment_flu[ids] + self.white_moment_flu[ids]
             + self.bias_moment_flu[ids]) / max(self.moment_scale_nm, 1e-9),
            start / self.episode_length_s,
            duration / max(duration_max, 1e-9),
            active,
        ])


def documented_statistics(model: DisturbanceModel, thrust_coefficient_n: float,
                          moment_coefficient_m: float, episode_length_s: float
                          ) -> dict[str, float]:
    """What ``model`` applies, from its definition (body frame, over whole episodes):

    - ``duty``: fraction of control steps with a non-zero force;
    - ``force_mean_n``: mean of each force component (N; 0 for every model here);
    - ``force_sigma_n``: σ of each body force component over the steps where a force acts (N);
    - ``moment_sigma_nm`` / ``yaw_moment_sigma_nm``: the same for the roll and pitch moments
      and for the yaw moment (N m; equal unless the model has a bias);
    - ``pulse_duty``: fraction of steps inside the pulse window.

    The pulse window must fit in the episode (t*_max + T*_max <= episode length)."""
    pulse, white, bias = model.pulse, model.white, model.bias
    force_unit_n = thrust_coefficient_n
    moment_unit_nm = thrust_coefficient_n * moment_coefficient_m
    pulse_duty = pulse.duration_max_s / 2.0 / episode_length_s if pulse else 0.0
    always = white is not None or bias is not None
    pulse_weight = pulse_duty if always else 1.0  # the pulse's share of the acting steps

    def pulse_var(scale: float) -> float:
        if pulse is None:
            return 0.0
        # uniform: E[F_x^2] = E|F|^2 / 3 = scale^2 / 9; gaussian-sign: F_x = +-s.
        return scale ** 2 / 9.0 if pulse.law == "uniform" else scale ** 2

    def uniform_var(scale: float) -> float:  # U(-scale, scale)
        return scale ** 2 / 3.0

    force_var = pulse_weight * pulse_var(pulse.force_ct * force_unit_n) if pulse else 0.0
    moment_var = pulse_weight * pulse_var(pulse.moment_ct_cm * moment_unit_nm) if pulse else 0.0
    yaw_var = moment_var
    if white is not None:
        force_var += uniform_var(white.force_ct * force_unit_n)
        moment_var += uniform_var(white.moment_ct_cm * moment_unit_nm)
        yaw_var += uniform_var(white.moment_ct_cm * moment_unit_nm)
    if bias is not None:
        force_var += uniform_var(bias.force_ct * force_unit_n)
        moment_var += uniform_var(bias.moment_ct_cm * moment_unit_nm)
        yaw_var += uniform_var(bias.yaw_moment_ct_cm * moment_unit_nm)
    return {"duty": 1.0 if always else pulse_duty, "pulse_duty": pulse_duty,
            "force_mean_n": 0.0, "force_sigma_n": math.sqrt(force_var),
            "moment_sigma_nm": math.sqrt(moment_var), "yaw_moment_sigma_nm": math.sqrt(yaw_var)}
