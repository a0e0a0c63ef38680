"""Shared test fixtures."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from rerun_report import pytest_configure  # noqa: F401  (the first failure of a rerun test)

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


#: Reruns of a test marked ``realtime`` after a failure.
REALTIME_RERUNS = 1


#: The pytest-xdist group (``make test`` runs two workers with ``--dist loadgroup``) of the
#: tests that must not overlap one another: the ``realtime`` flights, so that no two of them
#: share the two cores, and the users of the one Ray instance (``ray_address``).
WALL_CLOCK_GROUP = "wall-clock"
#: The group of the review tests that share one real-time flight (``demo_flight``), flown once.
DEMO_FLIGHT_GROUP = "demo-flight"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``realtime`` fly between real processes against wall-clock deadlines (the
    100 ms tilt watchdog, the stale-estimate monitor). On a shared machine, one stall of a few
    hundred ms misses such a deadline, so each gets one rerun (pytest-rerunfailures, listed in
    the summary as "rerun"). A real fault fails both runs.

    Under pytest-xdist the realtime tests and the Ray tests run one after another on one
    worker (``WALL_CLOCK_GROUP``), while the other worker takes the computing tests. The
    tests of the shared demo flight form a group of their own, realtime or not: they read one
    flight that tolerates a loaded machine, so it is flown once, beside the computing tests."""
    for item in items:
        fixtures = getattr(item, "fixturenames", ())
        realtime = item.get_closest_marker("realtime") is not None
        if realtime:
            item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS, reruns_delay=1))
        if "demo_flight" in fixtures:
            item.add_marker(pytest.mark.xdist_group(DEMO_FLIGHT_GROUP))
        elif realtime or "ray_address" in fixtures:
            item.add_marker(pytest.mark.xdist_group(WALL_CLOCK_GROUP))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def ray_address() -> Iterator[str]:
    """GCS address (127.0.0.1:PORT) of the one local Ray instance of the session (2 CPUs, on
    loopback, dashboard and usage stats off), started at the first test that asks for it;
    CLIs under test join it with ``--ray``/``--address``. Skips when Ray is not installed."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is not installed (the project's [ray] extra)")
    from atmo_deploy.scale.cluster import connect

    with connect("local", num_cpus=2) as cluster:
        yield cluster.address


@pytest.fixture(scope="session")
def thrust_stand_dir() -> Path:
    """The shared real thrust-stand recordings; skips when the folder is absent."""
    folder = SHARED / "data" / "thrust_stand"
    if not folder.is_dir():
        pytest.skip("../shared/data/thrust_stand is absent")
    return folder
