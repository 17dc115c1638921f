"""A pytest plugin: the run's last line counts the skipped tests and gives each reason,
"skipped 3: redis-server not installed (...) (2), ..." or "skipped 0". tests/conftest.py loads it."""

from __future__ import annotations

from collections import Counter

import pytest


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    # after the terminal reporter's own summary, so the line is the last one a run prints
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is None:
        return
    reasons = Counter(skip_reason(r) for r in reporter.stats.get("skipped", []))
    listed = ", ".join(f"{reason} ({n})" for reason, n in reasons.most_common())
    reporter.write_line(f"skipped {sum(reasons.values())}" + (f": {listed}" if listed else ""))


def skip_reason(report) -> str:
    longrepr = report.longrepr
    reason = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
    return reason.removeprefix("Skipped: ")
