//! Benchmark of the firmware in SIMULATED time (the ATmega328P's own clock in simavr, not this
//! machine's): the command round trip at the configured 115200 baud, from the first byte of a
//! command on the wire to the last stop bit of its reply, and the commands per second the
//! firmware sustains. Writes target/hil/bench.json (or $HIL_BENCH_OUT); asserts only that every
//! command was answered, never a time.
//!
//! simavr times a UART frame as 11 bits (it always counts a parity slot), and the Uno's
//! "115200" is 117647 baud (UBRR 16 with U2X), so one byte takes 93.5 us here against 85 us on
//! the board: wire-bound figures are about 10 % slower than a real Uno's.

use std::time::Instant;

use microsteer::rig::serial_coils::DeviceLine;

use super::board::{ok, Board, Kind, Raw, Speed};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Lock-step round trips [ms, simulated]: one command, its reply, the next.
fn round_trips(
    b: &mut Board,
    raw: &mut Raw,
    n: usize,
    body: impl Fn(usize) -> (String, &'static str),
) -> Vec<f64> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        b.refresh();
        let mark = b.events.len();
        let (line, verb) = body(i);
        ok(raw.command(&line), verb);
        let rtt = b.wait_for("the reply in the log", mark, |ev| {
            let start = ev.iter().position(|e| e.kind == Kind::RxStart)?;
            let t0 = ev[start].t_ns;
            let end = ev[start..].iter().position(|e| e.kind == Kind::RxEnd)? + start;
            ev[end..].iter().find_map(|e| match &e.kind {
                Kind::Tx { end_ns, .. } => Some(end_ns - t0),
                _ => None,
            })
        });
        out.push(rtt as f64 / 1e6);
    }
    out
}

/// Commands per simulated second with up to `window` commands unanswered.
fn sustained(
    b: &mut Board,
    raw: &mut Raw,
    n: usize,
    window: usize,
    body: impl Fn(usize) -> (String, &'static str),
) -> f64 {
    b.refresh();
    let mark = b.events.len();
    let (mut sent, mut answered) = (0, 0);
    let mut expected = std::collections::VecDeque::new();
    while answered < n {
        while sent < n && sent - answered < window {
            let (line, verb) = body(sent);
            raw.send_framed(&line);
            let seq: u16 = line.split(' ').next().unwrap().parse().unwrap();
            expected.push_back((seq, verb));
            sent += 1;
        }
        let (seq, verb) = expected.pop_front().unwrap();
        match raw.reply() {
            DeviceLine::Ok {
                seq: Some(s),
                verb: v,
                ..
            } if s == seq && v == verb => {}
            other => panic!("command {answered}: expected {seq} OK {verb}, got {other:?}"),
        }
        answered += 1;
    }
    let (first, last) = b.wait_for("every reply in the log", mark, |ev| {
        let first = ev.iter().find(|e| e.kind == Kind::RxStart)?.t_ns;
        let tx: Vec<u64> = ev
            .iter()
            .filter_map(|e| match &e.kind {
                Kind::Tx { end_ns, .. } => Some(*end_ns),
                _ => None,
            })
            .collect();
        (tx.len() >= n).then(|| (first, tx[n - 1]))
    });
    n as f64 / ((last - first) as f64 / 1e9)
}

fn set_body(i: usize) -> (String, &'static str) {
    // As the driver sends it: four currents with four decimals, changing every time.
    let a = if i % 2 == 0 { "0.1000" } else { "-0.2500" };
    (
        format!("{} SET {a} 0.0000 0.2500 -0.0500", i % 60000 + 10),
        "SET",
    )
}

fn ping_body(i: usize) -> (String, &'static str) {
    (format!("{} PING", i % 60000 + 10), "PING")
}

#[test]
fn bench_round_trip_and_throughput_in_simulated_time() {
    let mut b = Board::start(Speed::Max);
    let mut raw = b.raw();
    ok(raw.command("1 WDOG 60000"), "WDOG");
    let wall = Instant::now();
    b.refresh();
    let sim0 = b.events.last().unwrap().t_ns;

    let mut ping = round_trips(&mut b, &mut raw, 300, ping_body);
    let mut set = round_trips(&mut b, &mut raw, 300, set_body);
    // Two commands in flight, so the host's own pace (this machine's, which lets simulated time
    // pass between a reply and the next command) never limits the firmware. Not four: four
    // 42-byte SETs (168 bytes) queued at once can overflow the firmware's 64-byte receive
    // buffer while it answers the first (seen on a quiet machine: a CRC refusal), which the
    // driver never risks (one command in flight). Each reply is checked; a lost byte fails it.
    let set_rate = sustained(&mut b, &mut raw, 1000, 2, set_body);
    let ping_rate = sustained(&mut b, &mut raw, 1000, 2, ping_body);
    ok(raw.command("2 ZERO"), "ZERO");

    b.refresh();
    let sim_s = (b.events.last().unwrap().t_ns - sim0) as f64 / 1e9;
    let speed = sim_s / wall.elapsed().as_secs_f64();
    let report = serde_json::json!({
        "clock": "simulated (ATmega328P at 16 MHz in simavr), not wall time",
        "baud": 115200,
        "uart_byte_us_simulated": 93.5,
        "ping_round_trip_ms": {
            "median": median(&mut ping), "p10": percentile(&mut ping, 0.1),
            "p90": percentile(&mut ping, 0.9), "n": ping.len(),
            "command_bytes": ping_body(100).0.len() + 6,
        },
        "set_round_trip_ms": {
            "median": median(&mut set), "p10": percentile(&mut set, 0.1),
            "p90": percentile(&mut set, 0.9), "n": set.len(),
            "command_bytes": set_body(100).0.len() + 6,
        },
        "set_per_s_one_at_a_time_from_round_trip": 1e3 / median(&mut set.clone()),
        "set_per_s_two_in_flight": set_rate,
        "ping_per_s_two_in_flight": ping_rate,
        "simulation_speed_vs_real_time": speed,
    });
    let path = std::env::var_os("HIL_BENCH_OUT").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/hil/bench.json"),
        std::path::PathBuf::from,
    );
    std::fs::create_dir_all(path.parent().unwrap()).expect("bench output directory");
    std::fs::write(&path, serde_json::to_string_pretty(&report).unwrap())
        .expect("write bench.json");
    eprintln!("{}: {report:#}", path.display());
}
