"""Write a policy bundle: ``policy.onnx``, ``policy.pt`` (TorchScript) and ``policy.json``.

Both files compute the raw action mean (B, 5) from an observation (B, 69) of layout
:data:`atmo_deploy.contract.LAYOUT` (observation normalisation included); the consumer maps it
with :func:`atmo_deploy.contract.map_action`. ``policy.json`` carries what a loader checks
(layout name and version, sizes, control period, action mapping) and what a reader wants to know
(vehicle, randomisation, training steps and wall time, evaluation results).
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path
from typing import Any

import torch

from atmo_deploy import contract
from atmo_deploy.policy import METADATA_FILE, ONNX_FILE, TORCHSCRIPT_FILE

BUNDLE_SCHEMA = "atmo-policy/1"
# torch's ONNX exporter logs a warning per torchvision operator it cannot register; the policy
# uses none of them.
ONNX_REGISTRATION_LOGGER = "torch.onnx._internal.exporter._registration"


def bundle_metadata(control_period: float, tilt_rate_min: float, **extra: Any) -> dict[str, Any]:
    """The metadata a loader checks, plus ``extra`` keys (vehicle, training, evaluation...)."""
    return {
        "schema": BUNDLE_SCHEMA,
        "layout": contract.LAYOUT,
        "layout_version": contract.LAYOUT_VERSION,
        "obs_size": contract.OBS_SIZE,
        "action_size": contract.ACTION_SIZE,
        "history_length": contract.HISTORY_LENGTH,
        "control_period": control_period,
        "action_mapping": {**contract.ACTION_MAPPING, "tilt_rate_min": tilt_rate_min},
        "observation_fields": [
            {"name": f.name, "slice": [f.start, f.stop], "frame": f.frame, "unit": f.unit,
             "noise": f.noise} for f in contract.FIELDS
        ],
        "files": {"onnx": ONNX_FILE, "torchscript": TORCHSCRIPT_FILE,
                  "onnx_input": "obs", "onnx_output": "action"},
        **extra,
    }


def export_bundle(policy: torch.nn.Module, directory: str | Path, metadata: dict[str, Any]
                  ) -> Path:
    """Export ``policy`` (obs (B, 69) -> raw action (B, 5)) and ``metadata`` into ``directory``."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    policy = policy.eval()
    example = torch.zeros(1, contract.OBS_SIZE)
    batch = torch.export.Dim("batch", min=1)
    registration = logging.getLogger(ONNX_REGISTRATION_LOGGER)
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript deprecation notes
            with torch.no_grad():
                scripted = torch.jit.freeze(torch.jit.trace(policy, example))
            scripted.save(str(out / TORCHSCRIPT_FILE))
            torch.onnx.export(policy, (example,), str(out / ONNX_FILE), input_names=["obs"],
                              output_names=["action"], dynamo=True, external_data=False,
                              dynamic_shapes=({0: batch},), verbose=False)
    finally:
        registration.setLevel(level)
    (out / METADATA_FILE).write_text(json.dumps(metadata, indent=2, default=_plain) + "\n")
    return out


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"cannot write {type(value).__name__} to policy.json")
