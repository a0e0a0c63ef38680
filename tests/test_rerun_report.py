"""The first failure of a rerun test is printed in the summary (``tests/rerun_report.py``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

FLAKY_TEST = '''
from pathlib import Path

import pytest


@pytest.mark.flaky(reruns=1)
def test_fails_once():
    marker = Path(__file__).with_name("ran-once")
    if not marker.exists():
        marker.write_text("")
        raise AssertionError("stalled 180 ms in offboard")
'''


def _run_pytest(tmp_path: Path, *plugin: str) -> subprocess.CompletedProcess[str]:
    (tmp_path / "test_flaky.py").write_text(FLAKY_TEST)
    (tmp_path / "ran-once").unlink(missing_ok=True)
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir",
         str(tmp_path), "-c", "/dev/null", *plugin, str(tmp_path / "test_flaky.py")],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
        env={"PYTHONPATH": str(Path(__file__).parent), "PATH": "/usr/bin:/bin"})


def test_a_rerun_test_keeps_its_first_failure_in_the_summary(tmp_path):
    result = _run_pytest(tmp_path, "-p", "rerun_report")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 passed, 1 rerun" in result.stdout
    section = result.stdout.split("first failure of rerun")[1]
    assert "test_flaky.py::test_fails_once" in section
    assert "AssertionError: stalled 180 ms in offboard" in section


def test_without_the_plugin_the_rerun_drops_the_failure(tmp_path):
    result = _run_pytest(tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 passed, 1 rerun" in result.stdout
    assert "stalled 180 ms" not in result.stdout
