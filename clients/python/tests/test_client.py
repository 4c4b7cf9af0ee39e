"""The Python client against the real server on the twin: steering and waits, the circle
example recorded and read back (pandas, and the `mcap` reader as Foxglove reads it), and a run
cut off by kill -9 listed `interrupted` and readable after a restart."""

from __future__ import annotations

import base64
import json
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader

from microsteer_client import ApiError, Client, Obstacle

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import circle_experiment  # noqa: E402


def wait(what: str, probe, deadline_s: float = 60.0):
    end = time.monotonic() + deadline_s
    while True:
        v = probe()
        if v:
            return v
        assert time.monotonic() < end, f"gave up waiting for {what}"
        time.sleep(0.05)


def test_steering_waits_for_arrival_and_refusals_are_typed(server):
    with server.client("steer") as ms:
        ms.lease(take_over=True)
        ms.target(120.0, -80.0)
        ms.go("hold")
        s = ms.wait_until_arrived(timeout_s=60)
        dx, dy = s.position_um[0] - 120.0, s.position_um[1] - (-80.0)
        assert (dx * dx + dy * dy) ** 0.5 < 10.0
        ms.obstacles([Obstacle(0.0, 300.0, 50.0, 20.0)])
        plan = ms.plan("astar")
        assert isinstance(plan, dict)
        ms.hold()
        assert ms.status().mode == "hold"
        stopped = ms.estop("pytest")
        assert stopped["stopped"] and stopped["coils_zero"]
        # The loop latches the fault at its next tick.
        s = wait("the e-stop fault", lambda: ms.status().faults and ms.status())
        assert s.faults[0]["kind"] == "emergency_stop"
        with pytest.raises(ApiError) as refused:
            ms.go("hold")
        assert refused.value.status == 409
        ms.reset()
        ms.obstacles([])
        ms.idle()
    with Client(server.url) as viewer:
        with pytest.raises(ApiError) as e:
            viewer.target(0, 0)
        assert e.value.status == 401
    # The token without the lease id: a missing credential too.
    with server.client("no-lease") as op:
        with pytest.raises(ApiError) as e:
            op.target(0, 0)
        assert (e.value.status, e.value.error) == (401, "lease_required")
        op.release()  # holds none: nothing to give back


def test_a_jog_moves_the_bead_while_sent_and_lapses_when_not(server):
    with server.client("jogger") as ms:
        ms.lease(take_over=True)
        start = ms.status().position_um
        assert ms.jog(60.0, 0.0)["started"]

        def moved():
            ms.jog(60.0, 0.0)  # sent again well within the timeout
            time.sleep(0.1)
            return ms.status().position_um[0] > start[0] + 20.0

        wait("the bead to move along +x", moved)
        # Not sent again: the demand lapses and the coils go to zero, mode jog stays.
        s = wait("the demand to lapse", lambda: (st := ms.status()).currents_a == [0.0] * 4 and st)
        assert s.mode == "jog" and s.raw["jog"]["velocity_um_s"] == [0.0, 0.0]
        with pytest.raises(ApiError) as refused:
            ms.jog(1e5, 0.0)
        assert (refused.value.status, refused.value.field) == (422, "velocity_um_s")
        ms.idle()


def test_the_circle_example_records_a_run_and_its_metrics(server, capsys):
    code = circle_experiment.main(["--url", server.url, "--token", "pytest-operator-token",
                                   "--seconds", "12", "--frame-decimation", "3"])
    assert code == 0
    out = capsys.readouterr().out
    assert "mean_speed_um_s" in out and "rms_radius_error_um" in out, out
    # A fresh server's camera is the nominal one: the figures say so.
    assert "UNCALIBRATED: camera" in out, out
    assert circle_experiment.main(["--url", server.url, "--token", "pytest-operator-token",
                                   "--require-calibrated"]) == 3
    with server.client() as ms:
        runs = ms.runs(name="circle")
        assert len(runs) >= 1
        run_id = int(runs.index[0])
        run = ms.run(run_id)
        assert run.status == "completed" and run.ticks > 0 and run.frames > 0
        df = ms.samples(run_id)
        assert len(df) == run.ticks
        assert "estimate_x_um [um]" in df.columns and "current_px_a [A]" in df.columns
        assert (df["mode [-]"] == "follow").any()
        jpeg = ms.frame(run_id, 0)
        assert jpeg[:2] == b"\xff\xd8"


def test_a_recording_reads_as_foxglove_expects(server, tmp_path):
    with server.client() as ms:
        ms.lease(take_over=True)
        run = ms.start_run("read-back", frame_decimation=2)
        wait("ticks and frames", lambda: ms.run(run.id).frames >= 3)
        ms.stop_run(run.id)
        path = tmp_path / "run.mcap"
        assert ms.download_recording(run.id, str(path)) > 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) >= {"/camera", "/tick", "/scene", "/events", "/commands"}
        for c in channels.values():
            assert c.message_encoding == "json"
            assert schemas[c.schema_id].encoding == "jsonschema"
            json.loads(schemas[c.schema_id].data)
        assert schemas[channels["/camera"].schema_id].name == "foxglove.CompressedImage"
        images = 0
        for schema, channel, message in reader.iter_messages(topics=["/camera"]):
            image = json.loads(message.data)
            assert image["format"] == "jpeg"
            assert base64.b64decode(image["data"])[:2] == b"\xff\xd8"
            assert message.log_time == image["timestamp"]["sec"] * 10**9 + image["timestamp"]["nsec"]
            images += 1
        assert images >= 3
        ticks = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/tick"])]
        assert ticks and all("estimate_x_um" in t for t in ticks)
        assert [t["tick"] for t in ticks] == sorted(t["tick"] for t in ticks)


def test_kill_9_mid_run_leaves_it_interrupted_and_readable(fresh_server, tmp_path):
    with fresh_server.client() as ms:
        ms.lease(take_over=True)
        run = ms.start_run("killed", frame_decimation=1)
        ms.preset("circle", 800.0, centre_um=(0.0, 0.0))
        ms.go("follow")
        # Whole chunks holding 30 ticks on disk (the recorder writes one out every
        # flush_interval_s and says how many ticks are safe).
        durable = wait("30 ticks on disk", lambda: ms.run(run.id).flushed_ticks >= 30 and ms.run(run.id).flushed_ticks)
    fresh_server.kill9()
    fresh_server.start()
    with fresh_server.client() as ms:
        again = ms.run(run.id)
        assert again.status == "interrupted" and again.stop_reason == "crash"
        assert again.ticks >= durable, f"{durable} ticks were on disk before the kill"
        listed = ms.runs(status="interrupted")
        assert run.id in listed.index
        assert len(ms.samples(run.id)) == again.ticks
        path = tmp_path / "killed.mcap"
        ms.download_recording(run.id, str(path))
    # Repaired at the restart: a summary and footer, read through the index and front to back.
    assert read_both_ways(path) == again.ticks


def read_both_ways(path) -> int:
    """Read an MCAP file as Foxglove does (the seeking reader, through the summary's chunk
    indexes) and front to back (the non-seeking reader, to the footer); both must give the same
    messages, as the summary's statistics count them. The ticks."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "a summary"
        indexed = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    with open(path, "rb") as f:
        streamed = [(c.topic, m.log_time, m.data) for _, c, m in NonSeekingReader(f).iter_messages(log_time_order=False)]
    assert indexed == streamed
    assert len(indexed) == summary.statistics.message_count
    ticks = [json.loads(d)["tick"] for topic, _, d in indexed if topic == "/tick"]
    assert ticks == sorted(ticks)
    return len(ticks)


def test_a_run_still_recording_downloads_as_a_whole_file(server, tmp_path):
    with server.client() as ms:
        ms.lease(take_over=True)
        run = ms.start_run("growing", frame_decimation=1)
        durable = wait("30 ticks on disk", lambda: ms.run(run.id).flushed_ticks >= 30 and ms.run(run.id).flushed_ticks)
        path = tmp_path / "live.mcap"
        size = ms.download_recording(run.id, str(path))
        assert ms.run(run.id).status == "recording"
        ms.stop_run(run.id)
    assert size == path.stat().st_size
    assert read_both_ways(path) >= durable
