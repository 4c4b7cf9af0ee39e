#!/usr/bin/env python3
"""Fuzz the API from its own OpenAPI document with Schemathesis, against the real server.

Starts the test build's `target/debug/microsteer serve` on the twin (a known operator token in
MICROSTEER_OPERATOR_TOKEN, a free port, a temporary data directory), waits until it answers
`GET /api/v1/status`, takes the control lease (`POST /api/v1/lease`), runs

    schemathesis run URL/api/v1/openapi.json --url URL --checks all \
        -H "Authorization: Bearer $TOKEN" -H "X-Microsteer-Lease: $LEASE" ...

over every operation (all phases: examples, coverage, fuzzing, stateful), keeps the lease alive
while it runs, and stops the server. Exit status: Schemathesis's (0 = no failure), or 2 when the
server could not be started.

Usage: run_schemathesis.py [--max-examples N] [--seed S] [--max-time S] [-- extra schemathesis args]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
BIN = Path(os.environ.get("MICROSTEER_BIN", ROOT / "target" / "debug" / "microsteer"))
TOKEN = "schemathesis-operator-token"
START_DEADLINE_S = 120.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def call(url: str, method: str = "GET", headers: dict | None = None, body: bytes | None = None):
    """One request; (status, parsed JSON or None)."""
    req = urllib.request.Request(url, method=method, headers=headers or {}, data=body)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        try:
            return e.code, json.loads(e.read() or b"null")
        except ValueError:
            return e.code, None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-examples", type=int, default=15)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-time", type=int, default=None,
                    help="schemathesis --max-time [s]: fuzzing and stateful testing repeat until it is spent")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="fail when schemathesis has not finished after this long [s] (a hang)")
    ap.add_argument("--workers", default="1",
                    help="schemathesis workers (1: one request at a time, a reproducible run)")
    ap.add_argument("--report-dir", default=str(ROOT / "target" / "fuzz-api"))
    ap.add_argument("--keep", action="store_true", help="keep the temporary directory")
    ap.add_argument("extra", nargs="*", help="further schemathesis arguments (after --)")
    args = ap.parse_args()

    if not BIN.exists():
        print(f"{BIN} is missing: run `cargo test --locked --no-run` first", file=sys.stderr)
        return 2
    schemathesis = Path(sys.executable).parent / "schemathesis"
    tmp = Path(tempfile.mkdtemp(prefix="microsteer-fuzz-"))
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    config = tmp / "config.toml"
    config.write_text(
        f"""
[loop]
# A busy test machine runs a debug build late: overruns latch no fault here (tested in the
# Rust tests). The camera's frame deadline stays the default: the fuzzer stalls the camera
# (/sim/faults camera_stall_ms), and a deadline as long as server.command_timeout_s would hold
# the loop, and every command behind it, past that timeout.
overrun_limit = 10000

[server]
# Schemathesis probes each operation's authentication once with a wrong token (ignored_auth):
# some 45 wrong tokens in the first minutes, all from 127.0.0.1. The failed-token lockout (10 a
# minute by default; its own attack test is in tests/) would answer 429 to those probes, which
# is not what they test. A lockout this high never trips here.
max_failed_auth_per_min = 100000
# A long poll waits up to wait_s: bounded here (the document states the bound as wait_s's
# maximum) so that every answer comes within the max_response_time check's 10 s and the run
# stays short.
max_event_wait_s = 2.0

[calibration]
# Accepting a calibration writes this file: not the checkout's.
file = "{tmp / 'calibration.toml'}"
"""
    )
    log_path = tmp / "server.log"
    log = open(log_path, "ab")
    server = subprocess.Popen(
        [str(BIN), "--config", str(config), "serve", "--bind", f"127.0.0.1:{port}",
         "--data-dir", str(tmp / "data")],
        cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
        env={**os.environ, "MICROSTEER_OPERATOR_TOKEN": TOKEN,
             "RUST_LOG": os.environ.get("RUST_LOG", "warn")},
    )
    try:
        deadline = time.monotonic() + START_DEADLINE_S
        while True:
            if server.poll() is not None:
                print(f"the server exited:\n{log_path.read_text()}", file=sys.stderr)
                return 2
            try:
                status, body = call(f"{base}/api/v1/status")
                if status == 200 and body.get("estimate") is not None:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                print("the server did not start tracking the bead", file=sys.stderr)
                return 2
            time.sleep(0.05)

        auth = {"Authorization": f"Bearer {TOKEN}"}
        status, body = call(f"{base}/api/v1/lease", "POST", auth)
        if status != 200:
            print(f"could not take the lease: {status} {body}", file=sys.stderr)
            return 2
        lease_id = body["lease_id"]

        # The lease id goes to the hooks (tests/fuzz/hooks.py), which send it as the `lease`
        # security scheme and keep it alive with heartbeats (the server's default
        # lease_timeout_s, 5 s), taking it again when the run itself released it or took it
        # over: see the hooks' doc for why it is not a fixed -H header.
        env = {
            **os.environ,
            "SCHEMATHESIS_HOOKS": "hooks",
            "PYTHONPATH": os.pathsep.join(filter(None, [str(HERE), os.environ.get("PYTHONPATH")])),
            "MICROSTEER_FUZZ_BASE": base,
            "MICROSTEER_FUZZ_TOKEN": TOKEN,
            "MICROSTEER_FUZZ_LEASE": lease_id,
        }
        report = Path(args.report_dir)
        cmd = [
            str(schemathesis), "run", f"{base}/api/v1/openapi.json", "--url", base,
            "--checks", "all",
            "-H", f"Authorization: Bearer {TOKEN}",
            "--max-examples", str(args.max_examples),
            "--seed", str(args.seed),
            "--workers", str(args.workers),
            "--report", "junit",
            "--report-junit-path", str(report / "junit.xml"),
            "--no-color",
        ]
        # Left out, with the reason:
        # - GET /api/v1/ws is the WebSocket upgrade: after its 101 the connection carries
        #   WebSocket frames (the server speaks first), which Schemathesis's HTTP client would read
        #   as its next HTTP answer. Its messages have their own JSON Schema
        #   (/api/v1/ws/schema.json), checked against real sessions by tests/openapi.rs, and its
        #   refusals by tests/streams.rs.
        cmd += ["--exclude-path", "/api/v1/ws"]
        if args.max_time:
            cmd += ["--max-time", str(args.max_time)]
        cmd += args.extra
        t0 = time.monotonic()
        # In the temporary directory: Schemathesis and Hypothesis keep their example databases
        # in the working directory, so each run starts afresh and the checkout stays clean.
        try:
            rc = subprocess.call(cmd, cwd=tmp, env=env, timeout=args.budget_s)
        except subprocess.TimeoutExpired:
            print(f"schemathesis did not finish within --budget-s {args.budget_s:.0f} s", file=sys.stderr)
            rc = 1
        print(f"schemathesis: exit {rc} after {time.monotonic() - t0:.0f} s", flush=True)
        if server.poll() is not None:
            print(f"the server died during the run:\n{log_path.read_text()[-4000:]}", file=sys.stderr)
            return rc or 1
        return rc
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        log.close()
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
