"""The guest harness itself (conftest.py): these run where pytest runs, never in the guest."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from .conftest import GUEST_PYTEST_ARGS, GuestRun

#: A session as the guest runs one: a chatty test that passes, one that fails with a
#: message over several lines, one whose fixture fails.
_SESSION = '''
import pytest

def test_chatty():
    for k in range(200):
        print(f"step {k} of a long session")

def test_estimates():
    pairs = [(0.30, 0.31), (1.20, 1.21)]
    assert len(pairs) >= 5, f"clutch A: only {len(pairs)} ticks estimated by both\\nfirst pairs {pairs}"

@pytest.fixture
def bench():
    raise RuntimeError("the gateway did not start")

def test_needs_the_bench(bench):
    pass
'''


def test_the_report_of_a_failed_guest_run_carries_each_failures_assertion(tmp_path: Path) -> None:
    tests = tmp_path / "test_session.py"
    tests.write_text(_SESSION)
    done = subprocess.run([sys.executable, "-m", "pytest", *GUEST_PYTEST_ARGS, str(tests)], cwd=tmp_path,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120, check=False)
    names = ("test_chatty", "test_estimates", "test_needs_the_bench")
    run = GuestRun([f"{tests.name}::{name}" for name in names], done.returncode, done.stdout, done.stderr)
    assert run.outcomes() == {"passed": 1, "failed": 1, "error": 1}, done.stdout
    report = run.report()
    print(report)
    # The assertion, whole: its message on both lines and the values pytest shows.
    assert "AssertionError: clutch A: only 2 ticks estimated by both" in report, report
    assert "first pairs [(0.3, 0.31), (1.2, 1.21)]" in report, report
    assert "assert 2 >= 5" in report, report
    # The fixture's error, and the summary naming each failure.
    assert "RuntimeError: the gateway did not start" in report, report
    assert "FAILED test_session.py::test_estimates" in report, report
    assert "ERROR test_session.py::test_needs_the_bench" in report, report
    assert "1 failed, 1 passed, 1 error" in report, report
    # Not the passing test's output, which would bury the failures.
    assert "step 199 of a long session" not in report, report


def test_the_report_of_a_guest_that_ran_no_test_is_its_last_words() -> None:
    run = GuestRun(["test_x.py::test_y"], 125, "", "vcan-vm: error: cannot bring up vcan0\n")
    assert run.outcomes() == {}
    assert "vcan-vm: error: cannot bring up vcan0" in run.report()
