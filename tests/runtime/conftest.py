"""Fixtures of the runtime tests: vehicle processes on free loopback ports, policy bundles."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from atmo_deploy.runtime.sim import free_udp_port

HERE = Path(__file__).resolve().parent


@pytest.fixture
def fake_px4() -> Iterator[Callable[..., int]]:
    """Start the scripted PX4 stand-in (its own process); returns the port it sends to."""
    processes: list[subprocess.Popen[bytes]] = []

    def start(speed: float = 3.0, heartbeat_until: float | None = None,
              odometry_hz: float = 100.0, offboard_drift: float = 0.0,
              rc_handover_off_at: float | None = None, boot_time: float = 0.0,
              landed_state_lag: float = 0.0) -> int:
        port = free_udp_port()
        args = [sys.executable, str(HERE / "runtime_fake_px4.py"), str(port), "--speed",
                str(speed), "--odometry-hz", str(odometry_hz), "--offboard-drift",
                str(offboard_drift), "--boot-time", str(boot_time), "--landed-state-lag",
                str(landed_state_lag)]
        if rc_handover_off_at is not None:
            args += ["--rc-handover-off-at", str(rc_handover_off_at)]
        if heartbeat_until is not None:
            args += ["--heartbeat-until", str(heartbeat_until)]
        processes.append(subprocess.Popen(args))
        return port

    yield start
    for process in processes:
        process.kill()
        process.wait()


@pytest.fixture(scope="session")
def untrained_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A policy bundle of the ATMO network size with untrained weights (export path of
    atmo-train), for checks that do not need a policy that flies."""
    import torch

    from atmo_deploy import contract
    from atmo_deploy.train.export import bundle_metadata, export_bundle

    class Net(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mlp = torch.nn.Sequential(
                torch.nn.Linear(contract.OBS_SIZE, 128), torch.nn.ELU(),
                torch.nn.Linear(128, 128), torch.nn.ELU(), torch.nn.Linear(128, 128),
                torch.nn.ELU(), torch.nn.Linear(128, contract.ACTION_SIZE))

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return self.mlp(obs)

    torch.manual_seed(0)
    directory = tmp_path_factory.mktemp("bundle")
    export_bundle(Net(), directory, bundle_metadata(control_period=0.02, tilt_rate_min=-1.0))
    return directory
