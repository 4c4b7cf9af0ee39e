"""Schemathesis hooks of the fuzz run (loaded by run_schemathesis.py through SCHEMATHESIS_HOOKS).

Two things, each for a reason the run cannot do without:

1. **The lease id is a credential that the run itself can lose.** The fuzzer calls every
   operation, `DELETE /api/v1/lease` and `POST /api/v1/lease {"take_over": true}` (without the
   lease id, in the missing-header cases) among them: either leaves the lease id the run was
   started with stale, and every later command would only be answered 409. So the lease id is an
   auth provider here (the documented way to give Schemathesis a credential that changes), not a
   fixed `-H` header: `get` answers the lease id held now, and a keeper thread sends a heartbeat
   every second (the server's lease lapses after `server.lease_timeout_s`, 5 s) and takes the
   lease again (`take_over`) when the heartbeat says it is no longer the holder. Schemathesis
   leaves the provider out of the cases that test a missing or wrong lease header, so those still
   test the server's refusal. The operator token stays a fixed `-H` header.

2. **`POST /api/v1/sim/faults {"coils": "panic"}` is filtered out.** It is not a fault of the
   rig but a deliberate bug in the loop thread: it exists to show that a crashed loop zeroes the
   coils, answers 503 `loop_crashed` and stops the server (tests/safety.rs covers it). After it
   every answer is that 503 and then the server is gone, so nothing after it would be tested.
   Every other body of `/sim/faults` is fuzzed (camera and coil faults, camera stalls): the
   server must survive them and the run goes on with them latched (commands that drive answer
   409 until a reset, which the fuzzer also sends).
"""

from __future__ import annotations

import json
import os
import threading
import urllib.error
import urllib.request

import schemathesis

BASE = os.environ["MICROSTEER_FUZZ_BASE"]
TOKEN = os.environ["MICROSTEER_FUZZ_TOKEN"]
HEARTBEAT_S = 1.0


def _call(method: str, path: str, lease_id: str | None = None, body: dict | None = None):
    headers = {"Authorization": f"Bearer {TOKEN}", "X-Microsteer-Client": "fuzz-keeper"}
    if lease_id:
        headers["X-Microsteer-Lease"] = lease_id
    data = None
    if body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    req = urllib.request.Request(f"{BASE}/api/v1{path}", method=method, headers=headers, data=data)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, None


class _Keeper:
    """The lease id held now, kept alive and taken again when lost."""

    def __init__(self, lease_id: str):
        self.lock = threading.Lock()
        self.lease_id = lease_id
        self.retaken = 0
        threading.Thread(target=self._run, name="lease-keeper", daemon=True).start()

    def current(self) -> str:
        with self.lock:
            return self.lease_id

    def _run(self) -> None:
        stop = threading.Event()
        while not stop.wait(HEARTBEAT_S):
            try:
                status, body = _call("POST", "/lease/heartbeat", self.current())
                if status == 200 and body and body.get("holder"):
                    continue
                status, body = _call("POST", "/lease", None, {"take_over": True})
                if status == 200 and body:
                    with self.lock:
                        self.lease_id = body["lease_id"]
                        self.retaken += 1
            except OSError:
                pass


KEEPER = _Keeper(os.environ["MICROSTEER_FUZZ_LEASE"])


@schemathesis.auth(refresh_interval=None)
class OperatorLease:
    """The `lease` security scheme (`X-Microsteer-Lease`): the lease id held now."""

    def get(self, case, ctx):
        return KEEPER.current()

    def set(self, case, data, ctx):
        case.headers = case.headers or {}
        case.headers["X-Microsteer-Lease"] = data


@schemathesis.hook
def filter_case(ctx, case):
    """Leave out the loop-thread panic (see the module's doc); everything else goes."""
    if case.operation.path.endswith("/sim/faults") and case.method.upper() == "POST":
        body = case.body
        return not (isinstance(body, dict) and body.get("coils") == "panic")
    return True
