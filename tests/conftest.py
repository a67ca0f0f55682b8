"""Fixtures shared by every test: the contract, and a guard against leaked buses and threads."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import can.interfaces.virtual as virtual
import cantools
import pytest

from dbc import load_database


@pytest.fixture(scope="session")
def db() -> cantools.database.can.Database:
    """The shipped contract, loaded strictly."""
    return load_database()


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves a virtual bus open or a thread running."""
    threads_before = set(threading.enumerate())
    yield
    open_channels = {name: len(queues) for name, queues in virtual.channels.items() if queues}
    leaked_threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
    assert not open_channels, f"virtual buses left open: {open_channels}"
    assert not leaked_threads, f"threads left running: {leaked_threads}"
