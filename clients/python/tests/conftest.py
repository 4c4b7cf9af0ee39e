"""The real server (target/debug/microsteer, as `cargo test --no-run` builds it) on the twin,
started by the tests on a free port with a data directory of their own."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from microsteer_client import Client

ROOT = Path(__file__).resolve().parents[3]
BIN = Path(os.environ.get("MICROSTEER_BIN", ROOT / "target" / "debug" / "microsteer"))
TOKEN = "pytest-operator-token"
DEADLINE_S = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data = tmp / "data"
        self.config = tmp / "config.toml"
        self.config.write_text(
            f"""
[loop]
rate_hz = 30.0
stream_fps = 30.0
# A busy test machine runs a debug build late: neither overruns nor a late camera frame latch
# a fault here (both are tested in the Rust tests).
overrun_limit = 10000
frame_deadline_ms = 5000

[server]
# The default lease timeout (5 s): scripts that wait longer must keep the lease themselves.
lease_timeout_s = 5.0
web_dir = "{ROOT / 'web'}"
static_dir = "{ROOT / 'static'}"

[calibration]
file = "{tmp / 'calibration.toml'}"
"""
        )
        self.proc: subprocess.Popen | None = None
        self.log = tmp / "server.log"

    def start(self) -> None:
        assert BIN.exists(), f"{BIN} is missing: run `cargo test --locked --no-run` first"
        self.proc = subprocess.Popen(
            [str(BIN), "--config", str(self.config), "serve", "--bind", f"127.0.0.1:{self.port}",
             "--operator-token", TOKEN, "--data-dir", str(self.data)],
            cwd=ROOT, stdout=open(self.log, "ab"), stderr=subprocess.STDOUT,
            env={**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")},
        )
        deadline = time.monotonic() + DEADLINE_S
        while True:
            assert self.proc.poll() is None, f"the server exited: {self.log.read_text()}"
            try:
                with Client(self.url) as c:
                    if c.status().position_um is not None:
                        return
            except Exception:
                pass
            assert time.monotonic() < deadline, "the server did not start tracking the bead"
            time.sleep(0.05)

    def client(self, name: str = "pytest") -> Client:
        return Client(self.url, TOKEN, name=name)

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait()

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=DEADLINE_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("microsteer"))
    s.start()
    yield s
    s.stop()


@pytest.fixture
def fresh_server(tmp_path):
    s = Server(tmp_path)
    s.start()
    yield s
    s.stop()
