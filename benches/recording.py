"""Recording benchmark (issue 13): the real server on the twin at 30 Hz, the loop's period
jitter p99 with every frame recorded vs none, the recording's throughput [MB/s] and its size
per minute. Not a pass/fail test: it prints what it measured (medians over REPEATS phases).

    cargo test --locked --no-run && target/pyenv/bin/python benches/recording.py [SECONDS] [REPEATS]
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "clients" / "python" / "tests"))
from conftest import Server  # noqa: E402


def phase(ms, seconds: float, record: bool) -> dict:
    run = ms.start_run("bench", frame_decimation=1) if record else None
    t0 = time.monotonic()
    # A measurement window, not a wait for a condition; the lease is kept alive through it.
    while time.monotonic() - t0 < seconds:
        time.sleep(min(1.0, max(0.0, seconds - (time.monotonic() - t0))))
        ms.heartbeat()
    s = ms.status().raw["timing"]
    out = {"jitter_p99_ms": s["jitter_p99_ms"], "period_p99_ms": s["period_p99_ms"]}
    if run:
        run = ms.stop_run(run.id)
        wall = time.monotonic() - t0
        out["mb_s"] = run.size_bytes / 1e6 / wall
        out["mb_per_min"] = run.size_bytes / 1e6 / wall * 60
        out["dropped"] = run.dropped
        ms.delete_run(run.id)
    return out


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 12.0
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp))
        server.start()
        try:
            with server.client("bench") as ms:
                ms.lease(take_over=True)
                ms.preset("circle", 1200.0, centre_um=(0.0, 0.0))
                ms.go("follow")
                plain = [phase(ms, seconds, False) for _ in range(repeats)]
                rec = [phase(ms, seconds, True) for _ in range(repeats)]
        finally:
            server.stop()
    med = lambda rows, k: statistics.median(r[k] for r in rows)  # noqa: E731
    print(f"loop jitter p99, no recording:      {med(plain, 'jitter_p99_ms'):.2f} ms")
    print(f"loop jitter p99, every frame kept:  {med(rec, 'jitter_p99_ms'):.2f} ms")
    print(f"recording throughput:               {med(rec, 'mb_s'):.2f} MB/s")
    print(f"file size per minute:               {med(rec, 'mb_per_min'):.0f} MB")
    print(f"dropped ticks (all phases):         {sum(r['dropped'] for r in rec)}")


if __name__ == "__main__":
    main()
