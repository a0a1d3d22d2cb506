"""A local NATS server with JetStream (Debian's ``nats-server``), for the tests and the benchmarks.

One starter for everything that runs its own broker on loopback (tests/integration/fleet,
``bench/fleet.py``): a free port, a store directory, ready once it accepts connections,
stopped with SIGTERM (and started again on the same port and store: a broker restart).
Standard library only, so that a caller can ask ``find_nats_server()`` before the fleet
extra (nats-py) is known to be installed.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

from ..errors import SkydriftError

#: where Debian's package puts the server, besides PATH
_KNOWN_PATHS = ("/usr/sbin/nats-server", "/usr/bin/nats-server")


def find_nats_server() -> str | None:
    """The ``nats-server`` executable (PATH, then the Debian package's places), None when absent."""
    found = shutil.which("nats-server")
    if found:
        return found
    return next((p for p in _KNOWN_PATHS if Path(p).is_file()), None)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (the kernel's choice)."""
    s = socket.socket()
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


class NatsServer:
    """``nats-server -js`` on ``host:port`` with its store in ``store``.

    Parameters
    ----------
    store : directory of the JetStream store (kept across ``stop`` / ``start``).
    port : TCP port (default: a free one, chosen once, so a restart comes back on it).
    host : address to listen on.
    log : file that receives the server's output (default: discarded).
    executable : the server binary (default ``find_nats_server()``).
    """

    def __init__(self, store: Path, *, port: int | None = None, host: str = "127.0.0.1", log: Path | None = None,
                 executable: str | None = None) -> None:
        exe = executable or find_nats_server()
        if exe is None:
            raise SkydriftError("nats-server is not installed (apt-get install nats-server)")
        self.executable = exe
        self.store = Path(store)
        self.host = host
        self.port = int(port) if port is not None else free_tcp_port(host)
        self.log = log
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        """``nats://host:port``."""
        return f"nats://{self.host}:{self.port}"

    @property
    def pid(self) -> int | None:
        """The server's process id while it runs (None otherwise)."""
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None

    def start(self, timeout_s: float = 20.0) -> "NatsServer":
        """Start the server and wait until it accepts connections (``SkydriftError`` if it does not)."""
        out = open(self.log, "ab") if self.log is not None else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen([self.executable, "-js", "-sd", str(self.store), "-a", self.host, "-p", str(self.port)],
                                         stdout=out, stderr=subprocess.STDOUT if self.log is not None else subprocess.DEVNULL)
        finally:
            if self.log is not None:
                out.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SkydriftError(f"nats-server exited at start (status {self.proc.returncode})")
            try:
                socket.create_connection((self.host, self.port), timeout=0.5).close()
                return self
            except OSError:
                time.sleep(0.05)
        self.kill()
        raise SkydriftError(f"nats-server did not accept connections on {self.host}:{self.port} within {timeout_s:g} s")

    def stop(self, timeout_s: float = 20.0) -> None:
        """SIGTERM (a clean shutdown: the store is flushed) and wait; SIGKILL if it does not end."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()

    def kill(self) -> None:
        """SIGKILL and wait."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> "NatsServer":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.kill()
