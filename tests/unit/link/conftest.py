"""Fixtures for the link tests."""

from __future__ import annotations

import socket

import pytest


@pytest.fixture
def udp_socket():
    """Factory of bound loopback UDP sockets (closed after the test)."""
    made = []

    def make(timeout_s: float = 0.3) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(timeout_s)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()
