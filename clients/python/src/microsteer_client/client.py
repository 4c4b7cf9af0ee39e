"""The client: one `httpx.Client` for REST, `websockets` for the live stream.

Every call maps to one endpoint of `/api/v1` (see `/api/v1/docs`); refusals raise `ApiError`
with the server's `error`, `message` and `field`. Units are in every name (`x_um`, `time_s`).
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Optional, Sequence

import httpx


class ApiError(Exception):
    """A refusal: the HTTP status and the server's `{error, message, field}`."""

    def __init__(self, status: int, error: str, message: str, field: Optional[str] = None):
        super().__init__(f"{status} {error}: {message}" + (f" (field {field})" if field else ""))
        self.status = status
        self.error = error
        self.message = message
        self.field = field


@dataclass
class Lease:
    holder: Optional[str]
    held_for_s: float
    expires_in_s: float
    timeout_s: float

    @staticmethod
    def from_json(v: dict) -> "Lease":
        return Lease(v.get("holder"), v["held_for_s"], v["expires_in_s"], v["timeout_s"])


@dataclass
class Status:
    """The part of `GET /status` a script usually needs; `raw` has all of it."""

    tick: int
    time_s: float
    mode: str
    simulated: bool
    position_um: Optional[tuple[float, float]]
    target_um: Optional[tuple[float, float]]
    segment: Optional[int]
    finished: bool
    currents_a: list[float]
    faults: list[dict]
    raw: dict = field(repr=False)
    # What is still the nominal guess (`calibration_status.uncalibrated`: camera, timing,
    # field): a figure measured so is in nominal units.
    uncalibrated: list[str] = field(default_factory=list)
    # The estimator's model does not describe the bead (`model_mismatch`).
    model_mismatch: bool = False

    @staticmethod
    def from_json(v: dict) -> "Status":
        e = v.get("estimate")
        t = v.get("target_um")
        return Status(
            tick=v["tick"],
            time_s=v["time_s"],
            mode=v["mode"],
            simulated=v["simulated"],
            position_um=(e["x_um"], e["y_um"]) if e else None,
            target_um=(t[0], t[1]) if t else None,
            segment=v.get("segment"),
            finished=v.get("finished", False),
            currents_a=list(v["currents_a"]),
            faults=list(v["faults"]),
            raw=v,
            uncalibrated=list((v.get("calibration_status") or {}).get("uncalibrated", [])),
            model_mismatch=bool(v.get("model_mismatch", False)),
        )


@dataclass
class Obstacle:
    """A circular obstacle in the rig frame [um]."""

    x_um: float
    y_um: float
    radius_um: float
    boundary_um: float = 0.0

    def to_json(self) -> dict:
        return {"x_um": self.x_um, "y_um": self.y_um, "radius_um": self.radius_um,
                "boundary_um": self.boundary_um}


@dataclass
class Event:
    """One entry of `GET /events`: `kind` is its `event` (arrived, path_done, fault, ...)."""

    seq: int
    kind: str
    unix_time_s: float
    data: dict

    @staticmethod
    def from_json(v: dict) -> "Event":
        return Event(v["seq"], v["event"], v["unix_time_s"], v)


@dataclass
class Run:
    """A recorded run as the catalog has it."""

    id: int
    name: str
    operator: str
    status: str
    started_unix_s: float
    ended_unix_s: Optional[float]
    stop_reason: Optional[str]
    notes: str
    tags: list[str]
    metrics: dict
    size_bytes: int
    frame_every: int
    ticks: int
    frames: int
    flushed_ticks: int
    dropped: int
    software_version: str
    config: dict = field(repr=False)

    @staticmethod
    def from_json(v: dict) -> "Run":
        return Run(**{k: v[k] for k in Run.__dataclass_fields__})


class Client:
    """A session with one microsteer server.

    `token` (the operator token) makes the client an operator; without it, it may only read.
    `name` is a label in the server's lease and audit log. Commands need the control lease:
    `lease()` takes it and keeps the lease id it is given, sent with every request after
    (`X-Microsteer-Lease`); `heartbeat()` keeps it alive, `release()` gives it back. A command
    sent before `lease()` raises `ApiError` 401 `lease_required` (the lease id is a credential,
    like the token); one whose lease lapsed or was taken over, 409 (`lease_required` or
    `lease_held`): take it again with `lease()`.
    """

    def __init__(self, url: str = "http://127.0.0.1:8080", token: Optional[str] = None,
                 name: str = "python", timeout_s: float = 30.0):
        self.url = url.rstrip("/")
        self.token = token
        self.name = name
        headers = {"x-microsteer-client": name}
        if token:
            headers["authorization"] = f"Bearer {token}"
        self.http = httpx.Client(base_url=self.url + "/api/v1", headers=headers, timeout=timeout_s)
        self.lease_id: Optional[str] = None
        # The server's lease timeout [s] and when this client last refreshed the lease.
        self._lease_timeout_s = 5.0
        self._lease_seen = 0.0

    @classmethod
    def connect(cls, url: str = "http://127.0.0.1:8080", token: Optional[str] = None,
                name: str = "python", wait_s: float = 30.0) -> "Client":
        """A client once the server answers (waits up to `wait_s` for it to come up)."""
        c = cls(url, token, name)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                c.status()
                return c
            except (httpx.TransportError, ApiError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- plumbing ---------------------------------------------------------------------------

    def _request(self, method: str, path: str, body: Any = None, params: Optional[dict] = None,
                 timeout_s: Optional[float] = None) -> httpx.Response:
        kwargs: dict = {"params": params}
        if body is not None:
            kwargs["json"] = body
        if timeout_s is not None:
            kwargs["timeout"] = timeout_s
        r = self.http.request(method, path, **kwargs)
        if r.status_code >= 400:
            try:
                e = r.json()
            except ValueError:
                e = {"error": "http", "message": r.text}
            raise ApiError(r.status_code, e.get("error", "http"), e.get("message", ""), e.get("field"))
        return r

    def _json(self, method: str, path: str, body: Any = None, **kw: Any) -> Any:
        return self._request(method, path, body, **kw).json()

    # ---- state and steering -----------------------------------------------------------------

    def status(self) -> Status:
        return Status.from_json(self._json("GET", "/status"))

    def lease(self, take_over: bool = False) -> Lease:
        """Take the control lease (over another holder only with `take_over`)."""
        v = self._json("POST", "/lease", {"take_over": take_over})
        self.lease_id = v["lease_id"]
        self.http.headers["x-microsteer-lease"] = self.lease_id
        lease = Lease.from_json(v["lease"])
        self._lease_timeout_s = lease.timeout_s
        self._lease_seen = time.monotonic()
        return lease

    def release(self) -> None:
        """Give the lease back; nothing to do when this client holds none (the server answers a
        release without a lease id with 401 `lease_required`)."""
        if self.lease_id is None:
            return
        self._request("DELETE", "/lease")
        self.lease_id = None
        self.http.headers.pop("x-microsteer-lease", None)

    def heartbeat(self) -> None:
        self._request("POST", "/lease/heartbeat")
        self._lease_seen = time.monotonic()

    def _keep_lease(self) -> None:
        """While this client holds the lease, refresh it during long waits (every third of the
        server's timeout), so a script waiting for the bead does not lose control of the rig."""
        if self.lease_id and time.monotonic() - self._lease_seen > self._lease_timeout_s / 3:
            self.heartbeat()

    def _wait_chunk_s(self, left: float) -> float:
        """How long one long-poll may block: at most 30 s, and short enough to keep the lease."""
        chunk = min(left, 30.0)
        return min(chunk, self._lease_timeout_s / 3) if self.lease_id else chunk

    def target(self, x_um: float, y_um: float) -> int:
        """Set the target [um]; returns its revision."""
        return self._json("PUT", "/target", {"x_um": x_um, "y_um": y_um})["revision"]

    def clear_target(self) -> int:
        return self._json("DELETE", "/target")["revision"]

    def waypoints(self, points: Iterable[Sequence[float]], closed: bool = False) -> int:
        """Replace the waypoints [um] (pairs x, y)."""
        body = {"waypoints": [{"x_um": p[0], "y_um": p[1]} for p in points], "closed": closed}
        return self._json("PUT", "/waypoints", body)["revision"]

    def preset(self, name: str, size_um: float,
               centre_um: Optional[Sequence[float]] = None) -> dict:
        """Waypoints from a preset shape: circle, figure_eight, square (closed)."""
        body: dict = {"name": name, "size_um": size_um}
        if centre_um is not None:
            body["centre_um"] = list(centre_um)
        return self._json("POST", "/waypoints/preset", body)

    def obstacles(self, obstacles: Iterable[Obstacle]) -> int:
        """Replace the obstacles."""
        return self._json("PUT", "/obstacles", {"obstacles": [o.to_json() for o in obstacles]})["revision"]

    def go(self, mode: str = "follow") -> int:
        """Drive: `follow` the waypoints, `hold` the target, `potential` or `combined`; `auto`
        lets the server choose as the dashboard's Go does (the waypoints if any, else the target)."""
        if mode == "auto":
            return self._json("POST", "/go")["revision"]
        return self._json("PUT", "/mode", {"mode": mode})["revision"]

    def idle(self) -> int:
        return self.go("idle")

    def hold(self) -> int:
        """Stop moving and hold the bead where it is."""
        return self._json("POST", "/hold")["revision"]

    def jog(self, vx_um_s: float, vy_um_s: float) -> dict:
        """Drive by hand (mode jog): move through the water at (vx, vy) [um/s]. The demand holds
        for `loop.jog_timeout_s` (0.5 s by default): send it again sooner to keep moving; (0, 0)
        stops pushing. Refused (422, field `velocity_um_s`) above `loop.jog_max_speed_um_s` or
        above what the coils can give in that direction at the bead. The answer:
        `{"revision", "started", "velocity_um_s", "reach_um_s", "expires_in_s"}`."""
        return self._json("PUT", "/jog", {"vx_um_s": vx_um_s, "vy_um_s": vy_um_s})

    def estop(self, reason: str = "") -> dict:
        """Emergency stop: coils off, latched until `reset`. The answer says whether the
        driver confirmed zero: `{"stopped", "coils_zero", "latency_ms"}`."""
        return self._json("POST", "/estop", {"reason": reason})

    def reset(self) -> None:
        self._request("POST", "/reset")

    def plan(self, planner: str = "astar") -> dict:
        """Plan a path to the target (`astar`, `potential`, `combined`): the waypoints it set."""
        return self._json("POST", "/plan", {"planner": planner})

    # ---- waits ------------------------------------------------------------------------------

    def events_cursor(self) -> int:
        """The newest event's number: wait for what comes after it."""
        return self._json("GET", "/events")["last"]

    def events(self, after: int = 0, wait_s: float = 0.0,
               kinds: Optional[Sequence[str]] = None) -> tuple[list[Event], int]:
        """Events numbered above `after` (of `kinds`), waiting up to `wait_s` for one."""
        params: dict = {"after": after, "wait_s": wait_s}
        if kinds:
            params["types"] = ",".join(kinds)
        v = self._json("GET", "/events", params=params, timeout_s=wait_s + 30.0)
        return [Event.from_json(e) for e in v["events"]], v["last"]

    def wait_for(self, kinds: Sequence[str], after: Optional[int] = None,
                 timeout_s: float = 120.0) -> Event:
        """Block until an event of `kinds` numbered above `after` (default: from now)."""
        cursor = self.events_cursor() if after is None else after
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {', '.join(kinds)} within {timeout_s} s")
            self._keep_lease()
            found, cursor = self.events(cursor, self._wait_chunk_s(left), kinds)
            if found:
                return found[0]

    def wait_until_arrived(self, timeout_s: float = 120.0, tolerance_um: float = 5.0) -> Status:
        """Block until the bead is at the target (now, or the server's next `arrived`)."""
        cursor = self.events_cursor()
        s = self.status()
        if s.position_um and s.target_um and s.mode in ("hold", "potential", "combined"):
            dx, dy = s.position_um[0] - s.target_um[0], s.position_um[1] - s.target_um[1]
            if (dx * dx + dy * dy) ** 0.5 <= tolerance_um:
                return s
        event = self.wait_for(["arrived", "fault"], cursor, timeout_s)
        if event.kind == "fault":
            raise ApiError(409, "fault", event.data["fault"]["message"])
        return self.status()

    def wait_until_path_done(self, timeout_s: float = 300.0) -> Status:
        event = self.wait_for(["path_done", "fault"], None, timeout_s)
        if event.kind == "fault":
            raise ApiError(409, "fault", event.data["fault"]["message"])
        return self.status()

    def wait_until_time(self, time_s: float, timeout_s: float = 300.0, poll_s: float = 0.1) -> Status:
        """Block until the loop's time reaches `time_s` [s] (polls the status)."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.status()
            if s.time_s >= time_s:
                return s
            if time.monotonic() > deadline:
                raise TimeoutError(f"loop time {s.time_s:.2f} s has not reached {time_s} s")
            self._keep_lease()
            time.sleep(poll_s)

    # ---- runs -------------------------------------------------------------------------------

    def start_run(self, name: str, notes: str = "", tags: Sequence[str] = (),
                  frame_decimation: int = 1) -> Run:
        """Start recording (every `frame_decimation`th frame; 0: none)."""
        body = {"name": name, "notes": notes, "tags": list(tags), "frame_decimation": frame_decimation}
        return Run.from_json(self._json("POST", "/runs", body))

    def stop_run(self, run_id: int) -> Run:
        return Run.from_json(self._json("POST", f"/runs/{run_id}/stop"))

    def run(self, run_id: int) -> Run:
        return Run.from_json(self._json("GET", f"/runs/{run_id}"))

    def run_list(self, **filters: Any) -> list[Run]:
        """Runs, newest first; filters: status, tag, operator, name, since_unix_s, until_unix_s, limit."""
        params = {k: v for k, v in filters.items() if v is not None}
        return [Run.from_json(r) for r in self._json("GET", "/runs", params=params)["runs"]]

    def runs(self, **filters: Any):
        """The catalog as a pandas DataFrame (one row per run, indexed by id)."""
        import pandas as pd

        rows = []
        for r in self.run_list(**filters):
            row = {k: getattr(r, k) for k in Run.__dataclass_fields__ if k not in ("config", "metrics")}
            row.update({f"metric_{k}": v for k, v in r.metrics.items()})
            rows.append(row)
        df = pd.DataFrame(rows)
        return df.set_index("id") if not df.empty else df

    def samples(self, run_id: int):
        """The run's ticks as a pandas DataFrame (columns `key [unit]`, one row per tick)."""
        import pandas as pd

        text = self._request("GET", f"/runs/{run_id}/samples.csv").text
        return pd.read_csv(io.StringIO(text))

    def patch_run(self, run_id: int, notes: Optional[str] = None,
                  tags: Optional[Sequence[str]] = None) -> Run:
        body: dict = {}
        if notes is not None:
            body["notes"] = notes
        if tags is not None:
            body["tags"] = list(tags)
        return Run.from_json(self._json("PATCH", f"/runs/{run_id}", body))

    def delete_run(self, run_id: int) -> None:
        self._request("DELETE", f"/runs/{run_id}")

    def download_recording(self, run_id: int, path: str) -> int:
        """Save the run's MCAP file to `path`; its size [bytes]."""
        size = 0
        with self.http.stream("GET", f"/runs/{run_id}/recording.mcap") as r:
            if r.status_code >= 400:
                r.read()
                raise ApiError(r.status_code, "http", r.text)
            with open(path, "wb") as f:
                for chunk in r.iter_bytes():
                    f.write(chunk)
                    size += len(chunk)
        return size

    def frame(self, run_id: int, n: int) -> bytes:
        """The run's nth recorded frame, a JPEG."""
        return self._request("GET", f"/runs/{run_id}/frames/{n}.jpg").content

    # ---- the live stream --------------------------------------------------------------------

    async def stream(self, kinds: Sequence[str] = ("event",)):
        """Yield the WebSocket's text messages of `kinds` (telemetry, event, heartbeat) as dicts."""
        import websockets

        ws_url = self.url.replace("http", "ws", 1) + "/api/v1/ws"
        protocols = ["microsteer.v1"] + ([f"bearer.{self.token}"] if self.token else [])
        async with websockets.connect(ws_url, subprotocols=protocols, max_size=None) as ws:
            async for message in ws:
                if isinstance(message, bytes):
                    continue
                v = json.loads(message)
                if v.get("type") in kinds:
                    yield v
