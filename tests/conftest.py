"""Shared fixtures and the location of the team's shared data (optional)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests check equations, not speed (speed is measured in bench/): no per-example deadline,
# which a loaded CI machine would turn into spurious failures.  Tests that set their own keep it.
settings.register_profile("skydrift", deadline=None)
settings.load_profile("skydrift")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SKYDRIFT_SHARED", REPO.parent / "shared"))
SHARED_DATA = SHARED / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data, or skip the test when it is absent (fresh clone)."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present (tests that need the team's shared flight logs are skipped)")
    return SHARED_DATA


def _free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_udp_port():
    """Callable returning a free loopback UDP port (for live-link tests)."""
    return _free_udp_port
