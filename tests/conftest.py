import os

import pytest

import dgbench  # noqa: F401  first, so that it pins the numerics before anything loads numpy (dgbench/numerics.py)

# A test skips where a user lacks an extra (pytest.importorskip); CI installs the test extras,
# so there a skip means a test that never runs: .ci/run sets this and any skip fails the run.
NO_SKIPS = "DGBENCH_NO_SKIPS"


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter else []
    if os.environ.get(NO_SKIPS) and skipped and exitstatus == 0:
        reporter.ensure_newline()
        reporter.write_line(f"{NO_SKIPS} is set and {len(skipped)} test(s) skipped:", red=True)
        for report in skipped:
            reporter.write_line(f"  {report.nodeid}: {report.longrepr[-1] if isinstance(report.longrepr, tuple) else ''}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
