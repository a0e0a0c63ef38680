"""Load a policy bundle and fly it: :func:`load_policy` and :class:`RLController`.

A bundle is a directory with ``policy.json`` and ``policy.onnx`` and/or ``policy.pt``
(TorchScript), written by ``atmo-train`` (:mod:`atmo_deploy.train.export`). The path may name
the directory or one of the model files (then ``policy.json`` must lie beside it). Loading
checks the metadata against this code's contract (:mod:`atmo_deploy.contract`): layout name and
version, observation and action sizes, history length and, for the controller, the control
period; any mismatch raises :class:`~atmo_deploy.errors.AtmoError` with one line saying what
differs.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from atmo_deploy import contract
from atmo_deploy.control import Command, VehicleState
from atmo_deploy.errors import AtmoError
from atmo_deploy.vehicle import Vehicle

METADATA_FILE = "policy.json"
ONNX_FILE = "policy.onnx"
TORCHSCRIPT_FILE = "policy.pt"
RUN_BUNDLE_DIR = "policy"
"""Where a run directory of ``atmo-train`` keeps its exported bundle."""


class PolicyBundle:
    """A loaded policy: ``bundle(obs (N, 69) float32) -> raw action (N, 5)``.

    Attributes:
        metadata: the parsed ``policy.json``.
        path: the model file in use.
        backend: "onnxruntime" or "torchscript".
        tilt_rate_min: the lowest tilt rate fraction of the action mapping.
        control_period: the period the policy was trained at (s).
    """

    def __init__(self, metadata: dict[str, Any], path: Path) -> None:
        self.metadata = metadata
        self.path = path
        self.control_period = float(metadata["control_period"])
        self.tilt_rate_min = float(metadata["action_mapping"].get("tilt_rate_min", -1.0))
        if path.suffix == ".onnx":
            import onnxruntime as ort

            options = ort.SessionOptions()
            options.intra_op_num_threads = 1
            options.inter_op_num_threads = 1
            self._session = ort.InferenceSession(str(path), options,
                                                 providers=["CPUExecutionProvider"])
            self._input = self._session.get_inputs()[0].name
            self.backend = "onnxruntime"
        else:
            import torch

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                self._module = torch.jit.load(str(path)).eval()
            self.backend = "torchscript"

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Raw action means (N, 5) for observations (N, 69)."""
        x = np.ascontiguousarray(obs, dtype=np.float32)
        if self.backend == "onnxruntime":
            return self._session.run(None, {self._input: x})[0]
        import torch

        with torch.inference_mode():
            return self._module(torch.from_numpy(x)).numpy()


def _check(metadata: dict[str, Any], source: Path) -> None:
    expected = {
        "layout": contract.LAYOUT,
        "layout_version": contract.LAYOUT_VERSION,
        "obs_size": contract.OBS_SIZE,
        "action_size": contract.ACTION_SIZE,
        "history_length": contract.HISTORY_LENGTH,
    }
    for key, value in expected.items():
        if key not in metadata:
            raise AtmoError(f"{source}: policy metadata lacks {key!r}; not an atmo policy bundle")
        if metadata[key] != value or type(metadata[key]) is not type(value):
            raise AtmoError(f"{source}: policy {key} is {metadata[key]!r} but this code expects "
                            f"{value!r}; retrain or use a matching atmo-deploy version")
    if "control_period" not in metadata or "action_mapping" not in metadata:
        raise AtmoError(f"{source}: policy metadata lacks control_period or action_mapping")
    period = metadata["control_period"]
    if not _is_number(period) or not math.isfinite(period) or period <= 0:
        raise AtmoError(f"{source}: policy control_period must be a positive number of "
                        f"seconds, got {period!r}")
    mapping = metadata["action_mapping"]
    if not isinstance(mapping, dict):
        raise AtmoError(f"{source}: policy action_mapping must be an object, got "
                        f"{type(mapping).__name__}")
    tilt_rate_min = mapping.get("tilt_rate_min", -1.0)
    if not _is_number(tilt_rate_min) or not -1.0 <= tilt_rate_min <= 1.0:
        raise AtmoError(f"{source}: policy action_mapping.tilt_rate_min must be a number in "
                        f"[-1, 1], got {tilt_rate_min!r}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_model(bundle: PolicyBundle) -> None:
    """One inference on a batch of two zero observations: (2, 69) float32 in, (2, 5) finite
    out, or the model cannot fly this contract."""
    probe = np.zeros((2, contract.OBS_SIZE), dtype=np.float32)
    expected = f"(N, {contract.OBS_SIZE}) observations to (N, {contract.ACTION_SIZE}) actions"
    try:
        action = np.asarray(bundle(probe))
    except Exception as error:  # onnxruntime / torch raise their own types for bad graphs
        raise AtmoError(f"{bundle.path}: the model does not map {expected} "
                        f"({type(error).__name__})") from error
    if action.shape != (2, contract.ACTION_SIZE):
        raise AtmoError(f"{bundle.path}: the model does not map {expected} (it gave "
                        f"{action.shape} for (2, {contract.OBS_SIZE}))")
    if not np.all(np.isfinite(action)):
        raise AtmoError(f"{bundle.path}: the model's action for a zero observation is not "
                        "finite")


def load_policy(path: str | Path, backend: str | None = None) -> PolicyBundle:
    """Load a bundle directory, ``policy.onnx`` or ``policy.pt`` (``policy.json`` beside it).

    Args:
        path: bundle directory, model file, or a run directory of ``atmo-train`` (its
            exported bundle, ``policy/``).
        backend: "onnx" or "torchscript" for a directory (default: ONNX when present).
    """
    p = Path(path)
    if p.is_dir() and not (p / METADATA_FILE).exists() \
            and (p / RUN_BUNDLE_DIR / METADATA_FILE).exists():
        p = p / RUN_BUNDLE_DIR
    if p.is_dir():
        directory = p
        onnx, script = p / ONNX_FILE, p / TORCHSCRIPT_FILE
        if backend == "torchscript" or (backend is None and not onnx.exists()):
            model = script
        else:
            model = onnx
    elif p.exists():
        directory, model = p.parent, p
    else:
        raise AtmoError(f"{p}: no such policy file or directory")
    if model.suffix not in (".onnx", ".pt"):
        raise AtmoError(f"{model}: a policy file must be .onnx or .pt (TorchScript)")
    if not model.exists():
        raise AtmoError(f"{model}: missing from the policy bundle")
    meta_path = directory / METADATA_FILE
    try:
        metadata = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise AtmoError(f"{meta_path}: missing; a policy needs its policy.json") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise AtmoError(f"{meta_path}: unreadable ({error})") from error
    if not isinstance(metadata, dict):
        raise AtmoError(f"{meta_path}: expected a JSON object")
    _check(metadata, meta_path)
    try:
        bundle = PolicyBundle(metadata, model)
    except Exception as error:  # onnxruntime / torch raise their own types for bad files
        raise AtmoError(f"{model}: cannot load the model ({type(error).__name__})") from error
    _check_model(bundle)
    return bundle


class RLController:
    """A trained policy behind the :class:`~atmo_deploy.control.Controller` protocol.

    Builds the observation with :mod:`atmo_deploy.contract` from each :class:`VehicleState`
    (the state as estimated, with its latency), keeps the action history, runs the policy
    (onnxruntime, one thread) and maps the action. :attr:`infer_us` holds the last inference
    time (µs).
    """

    name = "rl"

    def __init__(self, policy: str | Path | PolicyBundle, vehicle: Vehicle | None = None) -> None:
        self.policy = policy if isinstance(policy, PolicyBundle) else load_policy(policy)
        self.control_period = self.policy.control_period
        if vehicle is not None and abs(vehicle.simulation.control_period
                                       - self.control_period) > 1e-9:
            raise AtmoError(f"policy control period {self.control_period} s differs from the "
                            f"vehicle's {vehicle.simulation.control_period} s")
        self.history = contract.ActionHistory(1)
        self.infer_us = 0.0
        self.last_raw_action = np.zeros(contract.ACTION_SIZE)

    def reset(self) -> None:
        """Forget the action history (back to :data:`atmo_deploy.contract.RESET_ACTION`)."""
        self.history.reset()
        self.infer_us = 0.0

    def observation(self, state: VehicleState) -> np.ndarray:
        """The (1, 69) observation of ``state`` with the current action history."""
        return contract.build_observation(
            (np.asarray(state.goal_enu, dtype=float) - state.position_enu)[None],
            state.rotation_matrix[None], np.asarray(state.velocity_enu, dtype=float)[None],
            np.asarray(state.rates_flu, dtype=float)[None], np.array([state.tilt_rad]),
            self.history.values)

    def act(self, state: VehicleState) -> Command:
        """The command for the next control period."""
        obs = self.observation(state)
        start = time.perf_counter()
        raw = self.policy(obs)[0]
        self.infer_us = (time.perf_counter() - start) * 1e6
        if not np.all(np.isfinite(raw)):
            raise AtmoError("policy output is not finite")
        self.last_raw_action = contract.clip_action(raw)
        self.history.push(raw[None])
        motors, tilt_rate = contract.map_action(raw, self.policy.tilt_rate_min)
        return Command(motors=motors, tilt_rate=float(tilt_rate))
