"""Keep the first failure of a rerun test in the terminal summary.

pytest-rerunfailures lists a test that failed and then passed as "RERUN" and drops the
failure's report, so a flake in CI leaves nothing to diagnose. This plugin prints the end of
each rerun failure's report in a section of its own. Under pytest-xdist the workers' reports
reach the controller, which prints them. ``tests/conftest.py`` registers it; ``-p
rerun_report`` loads it elsewhere.
"""

from __future__ import annotations

import pytest

#: Lines kept from the end of each rerun failure's report (the assertion and its message).
TAIL_LINES = 60


class RerunFailures:
    """Collects the reports of failed runs that were rerun and prints them at the end."""

    def __init__(self) -> None:
        self.reports: list[pytest.TestReport] = []

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.outcome == "rerun":
            self.reports.append(report)

    def pytest_terminal_summary(self, terminalreporter: pytest.TerminalReporter) -> None:
        for report in self.reports:
            terminalreporter.write_sep("_", f"first failure of rerun {report.nodeid}")
            lines = report.longreprtext.splitlines()
            if len(lines) > TAIL_LINES:
                terminalreporter.write_line(f"[... {len(lines) - TAIL_LINES} lines cut]")
            for line in lines[-TAIL_LINES:]:
                terminalreporter.write_line(line)


def pytest_configure(config: pytest.Config) -> None:
    if not config.pluginmanager.has_plugin("rerun-failures-report"):
        config.pluginmanager.register(RerunFailures(), "rerun-failures-report")
