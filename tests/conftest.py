"""Shared by every test: the contract, a guard against leaked buses and threads, hypothesis profiles."""

from __future__ import annotations

import fcntl
import logging
import os
import pty
import struct
import subprocess
import termios
import threading
from collections.abc import Callable, Iterator

import can.interfaces.virtual as virtual
import cantools
import pytest
from hypothesis import HealthCheck, settings

from clutch_gateway.dbc import load_database

# Property tests are deterministic so that a clean clone in CI runs exactly the examples
# a developer ran: derandomized, no example database carried between runs, and no
# per-example deadline (the 2-vCPU VM stalls for tens of milliseconds at random). Each
# test sets its own max_examples; `pytest --hypothesis-profile=explore` draws fresh ones.
settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("explore", parent=settings.get_profile("ci"), derandomize=False)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def db() -> cantools.database.can.Database:
    """The shipped contract, loaded strictly."""
    return load_database()


@pytest.fixture(scope="session", autouse=True)
def compiled_code() -> None:
    """Load the package's compiled code once, before any test; compile it on a fresh install.

    numba compiles each function at its first call and keeps it in its on-disk cache.
    Without this, whichever test came first after an installation would pay the
    compilation (20-50 s on a 2-vCPU VM) and its command would print the first-run notes
    that the tests of its output do not expect. The notes themselves are tested with an
    empty cache of their own (``tests/dbc/test_compiled.py``). The same for the gateway's
    kernels compiled ahead of time, which its commands load (``tests/dbc/test_kernels.py``):
    they are built here, and not loaded, so that this process runs numba's own.
    """
    from clutch_gateway.dbc.kernels import ensure_ahead_of_time
    from clutch_gateway.gateway.config import load_config
    from clutch_gateway.gateway.estimators.registry import default_registry
    from clutch_gateway.gateway.live import warm_up_core
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.rig import Rig
    from clutch_gateway.plant.scenario import load_scenario

    Rig(load_scenario("shift-1-2"), load_parameter_sets(), seed=0).run(5)
    db = load_database()
    registry = default_registry()
    for name in registry.names():
        spec = registry.lookup(name)
        assert spec is not None
        estimators = ",".join(f"{clutch}={name}" for clutch in sorted(spec.clutches))
        warm_up_core(db, load_config({"estimator": estimators}, {}, None))
    # Without a C compiler it cannot be built: the commands then say so, and run numba's.
    ensure_ahead_of_time(logging.getLogger(__name__))


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves a virtual bus open or a thread running."""
    threads_before = set(threading.enumerate())
    yield
    open_channels = {name: len(queues) for name, queues in virtual.channels.items() if queues}
    leaked_threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
    assert not open_channels, f"virtual buses left open: {open_channels}"
    assert not leaked_threads, f"threads left running: {leaked_threads}"


def _stderr_on_a_terminal(command: list[str]) -> str:
    """What ``command`` writes to stderr when stderr is a terminal (stdout discarded); it must exit 0."""
    master, slave = pty.openpty()
    # 24 x 80, as a terminal window has; a new pty is 0 x 0, and tqdm fits its bar into 0 columns.
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the terminal's other end is closed
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    assert proc.wait(timeout=300) == 0
    return b"".join(chunks).decode(errors="replace")


@pytest.fixture
def stderr_on_a_terminal() -> Callable[[list[str]], str]:
    """``run(command)``: the command's stderr as a terminal shows it (progress bars are drawn there)."""
    return _stderr_on_a_terminal
