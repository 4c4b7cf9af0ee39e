"""The circle experiment over REST, recorded: follow a 1200 um circle, record it once the bead
is on it (after a lead-in of `--lead-in` s of loop time from wherever it was), and print the
run's metrics (the server's, and the RMS radius error computed here from the CSV).

Before it reports a figure it says what the server has not calibrated (the camera from the
marker plate, the timing, the field): with any of them nominal it prints UNCALIBRATED, and
with `--require-calibrated` it refuses to run (exit 3). Calibrate the camera on the page's
marker-plate wizard first: an uncalibrated camera's micrometres are nominal ones.

    python circle_experiment.py --url http://127.0.0.1:8080 --token TOKEN [--seconds 15]
"""

from __future__ import annotations

import argparse
import math
import sys

from microsteer_client import Client, Run


def run_circle(ms: Client, seconds: float = 15.0, size_um: float = 1200.0,
               frame_decimation: int = 1, lead_in_s: float = 3.0) -> tuple[Run, dict]:
    """Follow the circle; after `lead_in_s` (the way onto it, not recorded), record `seconds`
    of loop time; the run and its metrics."""
    ms.lease(take_over=True)
    if ms.status().faults:
        ms.reset()
    shape = ms.preset("circle", size_um, centre_um=(0.0, 0.0))
    cx, cy = shape["centre_um"]
    ms.go("follow")
    ms.wait_until_time(ms.status().time_s + lead_in_s, timeout_s=lead_in_s * 10 + 60)
    run = ms.start_run("circle", notes=f"circle {size_um:.0f} um for {seconds} s",
                       tags=["circle", "example"], frame_decimation=frame_decimation)
    t0 = ms.status().time_s
    ms.wait_until_time(t0 + seconds, timeout_s=seconds * 10 + 60)
    ms.idle()
    run = ms.stop_run(run.id)
    df = ms.samples(run.id)
    x = df["truth_x_um [um]"].fillna(df["estimate_x_um [um]"])
    y = df["truth_y_um [um]"].fillna(df["estimate_y_um [um]"])
    following = df["mode [-]"] == "follow"
    radius_error = ((x - cx) ** 2 + (y - cy) ** 2) ** 0.5 - size_um / 2
    radius_error = radius_error[following].dropna()
    metrics = dict(run.metrics)
    metrics["rms_radius_error_um"] = float(math.sqrt((radius_error ** 2).mean())) if len(radius_error) else float("nan")
    metrics["ticks"] = run.ticks
    metrics["frames"] = run.frames
    metrics["dropped"] = run.dropped
    metrics["size_mb"] = run.size_bytes / 1e6
    return run, metrics


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="http://127.0.0.1:8080")
    p.add_argument("--token", required=True, help="the operator token the server printed")
    p.add_argument("--seconds", type=float, default=15.0, help="loop time to follow the circle [s]")
    p.add_argument("--frame-decimation", type=int, default=1, help="record every Nth frame (0: none)")
    p.add_argument("--lead-in", type=float, default=3.0, help="loop time to reach the circle first [s]")
    p.add_argument("--require-calibrated", action="store_true",
                   help="refuse to run (exit 3) while the camera, timing or field is uncalibrated")
    a = p.parse_args(argv)
    with Client.connect(a.url, a.token, name="circle-example") as ms:
        uncalibrated = ms.status().uncalibrated
        if uncalibrated and a.require_calibrated:
            print(f"refused: uncalibrated: {', '.join(uncalibrated)}", file=sys.stderr)
            return 3
        run, metrics = run_circle(ms, a.seconds, frame_decimation=a.frame_decimation,
                                  lead_in_s=a.lead_in)
        mismatch = metrics.get("model_mismatch_fraction", 0.0)
    if uncalibrated:
        print(f"UNCALIBRATED: {', '.join(uncalibrated)}: every figure below is in nominal units "
              "(calibrate the camera from the marker plate first)")
    if mismatch:
        print(f"MODEL MISMATCH for {100 * mismatch:.0f} % of the run: the bead did not move as the "
              "estimator's model predicts")
    print(f"run {run.id} ({run.name}): {run.status}, {run.stop_reason}")
    for k, v in sorted(metrics.items()):
        print(f"  {k:24s} {v:.3f}" if isinstance(v, float) else f"  {k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
