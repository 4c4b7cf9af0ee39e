//! Hardware in the loop: the real coil firmware (target/firmware/microsteer_coils.elf, built by
//! `make firmware`) runs on a simulated ATmega328P (simavr, tests/hil/harness.c) with a model of
//! its MCP4728 DAC, and the real host driver (`SerialCoils`) and CLI (`microsteer coils`) talk to
//! it over a pseudo-terminal. Run with `make hil`, which gives the harness and the ELF in
//! HIL_HARNESS and HIL_FIRMWARE; without them every test fails and says so.
//!
//! Times asserted here are simulated time read from the harness's log (the firmware's own
//! watchdog period), never wall-clock time. The board has no e-stop input: the sketch reads
//! none, so there is nothing to test for it; the enable line (D8) is tested instead.

mod bench;
mod board;

use std::time::Instant;

use board::{
    boots, framed, ok, outputs, refused, tx_lines, Board, Kind, Raw, Speed, AMPS_PER_CODE,
    ZERO_CODE,
};
use microsteer::physics::Currents;
use microsteer::rig::serial_coils::{crc16, parse_device_line, DeviceLine, SerialCoils};
use microsteer::rig::CoilDriver;
use rand::{Rng, SeedableRng};

/// The code the documented scaling gives for a current [A] on a coil with sign +1.
fn expected_code(current_a: f64) -> i32 {
    i32::from(ZERO_CODE) + (current_a / AMPS_PER_CODE).round() as i32
}

fn all_zero(o: &board::Outputs) -> bool {
    o.codes == [ZERO_CODE; 4] && !o.enable
}

// ---- identity and power-on ---------------------------------------------------------------

#[test]
fn power_on_state_is_zero_and_the_amplifiers_stay_disabled() {
    let mut b = Board::start(Speed::Max);
    let banner = b.wait_booted();
    assert!(
        banner.starts_with("! BOOT name=microsteer-coils version=1.0.0 reset=power*"),
        "{banner}"
    );
    assert!(!banner.contains("dac=missing"), "{banner}");
    let o = b.wait_outputs("the DAC at zero current", all_zero);
    assert_eq!(o.power_down, [0; 4], "every DAC channel powered on");
    // The DAC starts from its EEPROM (code 0 = -1 A); the enable line must hold the amplifiers
    // disabled from power-on until the sketch has set the DAC to zero current, and after.
    let boot_at = b
        .events
        .iter()
        .position(|e| matches!(&e.kind, Kind::Tx { text, .. } if text.starts_with("! BOOT")))
        .unwrap();
    for e in &b.events[..=boot_at] {
        assert_ne!(
            e.kind,
            Kind::Enable(true),
            "enabled during boot at {} ns",
            e.t_ns
        );
        if let Kind::DacError(text) = &e.kind {
            panic!("the DAC model saw an unexpected transfer: {text}");
        }
    }
    let configs: Vec<_> = b
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            Kind::DacConfig(c) => Some(c.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(
        configs,
        ["dac_vref 0000", "dac_gain 0000"],
        "VREF = VDD, gain x1"
    );
    // Idle, it stays so and quiet: no watchdog event while every coil is off.
    let mut raw = Raw::open(&b.pty);
    let applied = ok(raw.command("1 PING"), "PING");
    assert_eq!(applied, ["0.0000"; 4]);
}

#[test]
fn ping_and_identity_through_the_real_driver_and_the_cli() {
    let mut b = Board::start(Speed::Realtime);
    b.wait_booted();
    {
        let mut coils = SerialCoils::open(&b.settings(), 0.8).expect("handshake with the firmware");
        let id = coils.identity().clone();
        assert_eq!(id.name, "microsteer-coils");
        assert_eq!(id.version, "1.0.0");
        assert_eq!(id.protocol, 1);
        assert_eq!(id.limit_a, 0.8);
        assert!((id.step_a - AMPS_PER_CODE).abs() < 1e-8, "{}", id.step_a);
        assert_eq!(id.watchdog_ms, 1000);
        assert_eq!(coils.ping().expect("ping"), Currents::ZERO);
    }
    let out = microsteer(&["coils", "--port", &b.pty, "--ping"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("microsteer-coils 1.0.0 (protocol 1)"),
        "{stdout}"
    );
    assert!(stdout.contains("ping:"), "{stdout}");
    b.refresh();
    assert_eq!(boots(&b.events), 1);
}

fn microsteer(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run microsteer")
}

/// `microsteer doctor` on a rig whose coils are the firmware on the simulated Uno: the firmware
/// row names it and its version; the twin's camera behind real coils is the one failure.
#[test]
fn doctor_names_the_firmware_and_its_version() {
    let mut b = Board::start(Speed::Realtime);
    b.wait_booted();
    let s = b.settings();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("rig.toml");
    std::fs::write(
        &config,
        format!(
            "[hardware]\ncoils = \"serial\"\ncamera = \"sim\"\n\
             [serial]\nport = {:?}\nreply_timeout_ms = {}\nopen_timeout_ms = {}\nheartbeat_ms = {}\n\
             firmware_watchdog_ms = 2000\n\
             [recording]\ndata_dir = {:?}\n",
            s.port,
            s.reply_timeout_ms,
            s.open_timeout_ms,
            s.heartbeat_ms,
            dir.path().join("data")
        ),
    )
    .unwrap();
    let out = microsteer(&["--config", config.to_str().unwrap(), "doctor", "--json"]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    let row = |name: &str| {
        report["checks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {report}"))
            .clone()
    };
    let firmware = row("coil firmware");
    assert_eq!(firmware["status"], "ok", "{report}");
    let detail = firmware["detail"].as_str().unwrap();
    assert!(
        detail.contains("microsteer-coils 1.0.0 (protocol 1)") && detail.contains(&s.port),
        "{detail}"
    );
    assert_eq!(row("camera")["status"], "fail", "{report}");
    assert_eq!(row("field calibration")["status"], "warn", "{report}");
    let failed: Vec<_> = report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["status"] == "fail")
        .map(|c| c["name"].clone())
        .collect();
    assert_eq!(failed, ["camera"], "{report}");
    assert_eq!(out.status.code(), Some(2));
    // The doctor left the coils at zero.
    b.wait_outputs("the coils at zero after the doctor", all_zero);
}

// ---- currents ----------------------------------------------------------------------------

#[test]
fn currents_become_dac_codes_within_one_lsb_with_the_right_signs() {
    let mut b = Board::start(Speed::Realtime);
    b.wait_booted();
    let mut coils = SerialCoils::open(&b.settings(), 0.8).expect("handshake");
    let cases: [[f64; 4]; 6] = [
        [0.1, 0.0, 0.25, -0.05],
        [0.8, -0.8, 0.0, 0.0],
        [-0.3333, 0.0001, 0.5, -0.0007],
        [0.0, 0.0, -0.8, 0.8],
        [0.00024, -0.00025, 0.7999, -0.123],
        [0.0, 0.0, 0.0, 0.0],
    ];
    for currents in cases {
        coils.apply(&Currents(currents)).expect("SET");
        let want: Vec<i32> = currents.iter().map(|&i| expected_code(i)).collect();
        let any_on = want.iter().any(|&c| c != i32::from(ZERO_CODE));
        let o = b.wait_outputs(&format!("the DAC codes for {currents:?} A"), |o| {
            o.codes
                .iter()
                .zip(&want)
                .all(|(&got, &w)| (i32::from(got) - w).abs() <= 1)
                && o.enable == any_on
        });
        for (ch, (&i, &code)) in currents.iter().zip(&o.codes).enumerate() {
            let code = i32::from(code);
            let zero = i32::from(ZERO_CODE);
            let sign_ok = if i.abs() < AMPS_PER_CODE / 2.0 {
                (code - zero).abs() <= 1
            } else if i > 0.0 {
                code > zero
            } else {
                code < zero
            };
            assert!(sign_ok, "channel {ch}: {i} A gave code {code}");
        }
        assert_eq!(o.power_down, [0; 4]);
        // The firmware's echo agrees with the DAC it drives.
        let applied = coils.applied();
        for (ch, (&a, &code)) in applied.0.iter().zip(&o.codes).enumerate() {
            let from_code = (f64::from(code) - f64::from(ZERO_CODE)) * AMPS_PER_CODE;
            assert!(
                (a - from_code).abs() < 1e-4 + 1e-6,
                "channel {ch}: echo {a} A, code {code}"
            );
        }
    }
    coils.safe_off().expect("safe off");
    b.refresh();
    assert!(all_zero(&outputs(&b.events)));
    assert!(!b.events.iter().any(|e| matches!(e.kind, Kind::DacError(_))));
}

#[test]
fn over_limit_currents_are_refused_with_their_error_and_nothing_changes() {
    let mut b = Board::start(Speed::Max);
    let mut raw = b.raw();
    ok(raw.command("1 WDOG 60000"), "WDOG");
    ok(raw.command("2 SET 0.1 0 0 0"), "SET");
    b.wait_outputs("+x on", |o| o.enable);
    let mark = {
        b.refresh();
        b.events.len()
    };
    for (body, want) in [
        ("3 SET 0.9 0 0 0", "LIMIT +x 0.9000 limit 0.8000"),
        ("4 SET 0 0 0 -0.8001", "LIMIT -y -0.8001 limit 0.8000"),
        ("5 SET 0 -1.5 0 0", "LIMIT -x -1.5000 limit 0.8000"),
        ("6 SET 0 0 800 0", "LIMIT +y 800.0000 limit 0.8000"),
    ] {
        let (code, text) = refused(raw.command(body));
        assert_eq!(format!("{code} {text}"), want, "{body}");
    }
    let still = ok(raw.command("7 PING"), "PING");
    assert_eq!(still, ["0.1001", "0.0000", "0.0000", "0.0000"]);
    b.refresh();
    let changes: Vec<_> = b.events[mark..]
        .iter()
        .filter(|e| matches!(e.kind, Kind::Dac { .. } | Kind::Enable(_)))
        .collect();
    assert!(changes.is_empty(), "outputs changed: {changes:?}");
}

// ---- the command watchdog ----------------------------------------------------------------

/// SET `body`, then wait for the watchdog; returns (time of the SET's line end, time the enable
/// line dropped, time the last channel reached zero), all simulated [ns].
fn trip_watchdog(b: &mut Board, raw: &mut Raw, body: &str, period_ms: u64) -> (u64, u64, u64) {
    b.refresh();
    let mark = b.events.len();
    ok(raw.command(body), "SET");
    let event = raw.line();
    assert_eq!(
        parse_device_line(&event),
        Ok(DeviceLine::Event {
            what: "WDOG".into(),
            values: vec![period_ms.to_string()]
        }),
        "{:?}",
        String::from_utf8_lossy(&event)
    );
    b.wait_for("the watchdog's zeroing in the log", mark, |ev| {
        let on = ev.iter().position(|e| e.kind == Kind::Enable(true))?;
        let off = on
            + ev[on..]
                .iter()
                .position(|e| e.kind == Kind::Enable(false))?;
        let zeroed = ev[off..].iter().scan([1u16; 4], |codes, e| {
            if let Kind::Dac { channel, code, .. } = e.kind {
                codes[channel] = code;
            }
            Some((*codes == [ZERO_CODE; 4], e.t_ns))
        });
        let zero_at = zeroed.filter(|(z, _)| *z).map(|(_, t)| t).next()?;
        let set_at = ev[..on].iter().rev().find(|e| e.kind == Kind::RxEnd)?.t_ns;
        Some((set_at, ev[off].t_ns, zero_at))
    })
}

#[test]
fn the_command_watchdog_zeroes_every_channel_and_disables_after_its_period() {
    let mut b = Board::start(Speed::Max);
    let mut raw = b.raw();
    // After a reset the period is 1000 ms.
    let (set, off, zero) = trip_watchdog(&mut b, &mut raw, "1 SET 0.1 -0.2 0.3 -0.4", 1000);
    let ms = |ns: u64| ns as f64 / 1e6;
    assert!(
        off - set > 1_000_000_000 && off - set < 1_005_000_000,
        "enable dropped {} ms (simulated) after the last valid command; the period is 1000 ms",
        ms(off - set)
    );
    assert!(
        zero >= off,
        "the amplifiers are disabled before the DAC is zeroed"
    );
    assert!(
        zero - off < 1_000_000,
        "zeroed {} ms after disabling",
        ms(zero - off)
    );
    b.refresh();
    assert!(all_zero(&outputs(&b.events)));
    // A period set by WDOG; heartbeats (PING) and refused commands.
    ok(raw.command("2 WDOG 200"), "WDOG");
    let (set, off, _) = trip_watchdog(&mut b, &mut raw, "3 SET 0 0 0 0.05", 200);
    assert!(
        off - set > 200_000_000 && off - set < 205_000_000,
        "enable dropped {} ms (simulated) after the last valid command; the period is 200 ms",
        ms(off - set)
    );
    b.refresh();
    assert!(all_zero(&outputs(&b.events)));
    assert_eq!(boots(&b.events), 1);
    // An idle board never trips: PING still answers with zeros and no event comes first.
    assert_eq!(ok(raw.command("4 PING"), "PING"), ["0.0000"; 4]);
}

#[test]
fn heartbeats_hold_the_currents_and_only_valid_commands_feed_the_watchdog() {
    // At the wall clock's pace, so a busy host cannot starve the firmware of heartbeats in
    // simulated time it did not live through.
    let mut b = Board::start(Speed::Realtime);
    let mut raw = b.raw();
    ok(raw.command("1 WDOG 500"), "WDOG");
    ok(raw.command("2 SET 0.2 0 0 0"), "SET");
    b.refresh();
    let start = b.events.last().map_or(0, |e| e.t_ns);
    let mut seq = 3;
    loop {
        assert_eq!(ok(raw.command(&format!("{seq} PING")), "PING")[0], "0.2002");
        seq += 1;
        b.refresh();
        if b.events.last().map_or(0, |e| e.t_ns) > start + 2_000_000_000 {
            break;
        }
    }
    b.refresh();
    assert!(
        outputs(&b.events).enable,
        "held through 2 s (simulated) of heartbeats"
    );
    assert!(!tx_lines(&b.events).iter().any(|l| l.starts_with("! WDOG")));
    // Refused lines do not feed it: it trips while they keep coming.
    let deadline = Instant::now() + board::DEADLINE;
    loop {
        raw.send(b"PING*0000\n");
        let line = raw.line();
        match parse_device_line(&line).expect("readable") {
            DeviceLine::Refused { code, .. } => assert_eq!(code, "CRC"),
            DeviceLine::Event { what, .. } if what == "WDOG" => break,
            other => panic!("{other:?}"),
        }
        assert!(Instant::now() < deadline, "no watchdog trip");
    }
    b.wait_outputs("zero after the trip", all_zero);
}

// ---- corrupted input ---------------------------------------------------------------------

/// What `holding_board` holds, as `PING` reports it [A].
const HELD: [&str; 4] = ["0.1001", "-0.2002", "0.2998", "0.0000"];

/// A board holding known currents with the watchdog at its longest, and the log position.
fn holding_board() -> (Board, Raw, usize) {
    let mut b = Board::start(Speed::Max);
    let mut raw = b.raw();
    ok(raw.command("1 WDOG 60000"), "WDOG");
    ok(raw.command("2 SET 0.1 -0.2 0.3 0"), "SET");
    b.wait_outputs("the held currents", |o| o.enable);
    b.refresh();
    let mark = b.events.len();
    (b, raw, mark)
}

/// Nothing reset, nothing changed since `mark`, and the firmware still holds what it held.
fn assert_untouched(b: &mut Board, raw: &mut Raw, mark: usize) {
    assert_eq!(ok(raw.command("9 PING"), "PING"), HELD);
    b.refresh();
    assert_eq!(boots(&b.events), 1, "the firmware restarted");
    let changes: Vec<_> = b.events[mark..]
        .iter()
        .filter(|e| {
            matches!(
                e.kind,
                Kind::Dac { .. } | Kind::Enable(_) | Kind::DacError(_)
            )
        })
        .collect();
    assert!(changes.is_empty(), "the outputs changed: {changes:?}");
}

fn expect_err(raw: &mut Raw, line: &[u8], code: &str) {
    raw.send(line);
    let reply = raw.reply();
    match &reply {
        DeviceLine::Refused { code: c, .. } if c == code => {}
        other => panic!(
            "{:?}: expected ERR {code}, got {other:?}",
            String::from_utf8_lossy(line)
        ),
    }
}

#[test]
fn corrupted_frames_are_refused_with_a_clear_error_and_change_nothing() {
    let (mut b, mut raw, mark) = holding_board();
    let good = framed(b"3 SET 0.5000 0.0000 0.0000 0.0000");
    // One character changed after the checksum was computed.
    let mut flipped = good.clone();
    flipped[6] = b'6';
    expect_err(&mut raw, &flipped, "CRC");
    // The checksum itself wrong, not hex, too short, too long, lower-case but wrong.
    expect_err(&mut raw, b"3 SET 0.5 0 0 0*0000\n", "CRC");
    expect_err(&mut raw, b"3 SET 0.5 0 0 0*ZZZZ\n", "CRC");
    expect_err(&mut raw, b"3 SET 0.5 0 0 0*12\n", "CRC");
    expect_err(&mut raw, b"3 SET 0.5 0 0 0*123456\n", "CRC");
    expect_err(&mut raw, b"3 SET 0.5 0 0 0*\n", "CRC");
    // Two frames run together (a lost line end): the checksum covers the whole line.
    let mut joined = good[..good.len() - 1].to_vec();
    joined.extend_from_slice(&framed(b"4 PING"));
    expect_err(&mut raw, &joined, "CRC");
    // Malformed commands.
    for (line, code) in [
        (&b"SET 0.5 0 0\n"[..], "PARSE"),
        (b"SET 0.5 0 0 0 0\n", "PARSE"),
        (b"SET 1e-1 0 0 0\n", "PARSE"),
        (b"SET nan 0 0 0\n", "PARSE"),
        (b"SET 0x1 0 0 0\n", "PARSE"),
        (b"SET --1 0 0 0\n", "PARSE"),
        (b"SET 0.1.2 0 0 0\n", "PARSE"),
        (b"SET . 0 0 0\n", "PARSE"),
        (b"SET 0.0000000000001 0 0 0\n", "PARSE"),
        (b"WDOG 10\n", "RANGE"),
        (b"WDOG 60001\n", "RANGE"),
        (b"WDOG x\n", "RANGE"),
        (b"PING 1\n", "PARSE"),
        (b"65536 PING\n", "PARSE"),
        (b"123456 PING\n", "PARSE"),
        (b"7\n", "PARSE"),
        (b"FIRE\n", "UNKNOWN"),
        (b"\xC3\xA9\n", "PARSE"),
        (b"PI\x7FNG\n", "PARSE"),
        (b"PING\tx\n", "PARSE"),
    ] {
        expect_err(&mut raw, line, code);
    }
    // Overlong lines: 64 characters and far more.
    let mut long = vec![b'A'; 64];
    long.push(b'\n');
    expect_err(&mut raw, &long, "LONG");
    let mut longer = b"3 SET 0.5 0 0 0 ".repeat(40);
    longer.push(b'\n');
    expect_err(&mut raw, &longer, "LONG");
    // 63 characters is still a line.
    let mut max = b"ZERO".to_vec();
    max.resize(63, b'Z');
    max.push(b'\n');
    expect_err(&mut raw, &max, "UNKNOWN");
    // Empty lines and lone CRs are ignored without a reply: the PING after them answers.
    raw.send(b"\n\r\n   \n");
    assert_untouched(&mut b, &mut raw, mark);
}

/// Defect (a): `SET 999999999999 0 0 0` was refused with the value printed by dtostrf into a
/// 16-byte buffer; the 17 characters and the NUL overran the stack. No checksum is needed.
#[test]
fn a_huge_refused_current_is_echoed_without_overrunning_the_stack() {
    let (mut b, mut raw, mark) = holding_board();
    for line in [
        &b"SET 999999999999 0 0 0\n"[..],
        b"SET 0 -99999999999 0 0\n",
        b"SET 0 0 0 999999999.99\n",
    ] {
        raw.send(line);
        let (code, text) = refused(raw.reply());
        assert_eq!(code, "LIMIT", "{:?}", String::from_utf8_lossy(line));
        assert!(text.ends_with("limit 0.8000"), "{text}");
    }
    assert_untouched(&mut b, &mut raw, mark);
}

/// Defect (b): a NUL byte ended the C string early, so the `*CRC` after it was never seen and
/// the command before it ran unchecked.
#[test]
fn a_nul_byte_inside_a_line_does_not_switch_the_crc_check_off() {
    let (mut b, mut raw, mark) = holding_board();
    for line in [
        &b"3 SET 0.5 0 0 0\0*0000\n"[..],
        b"3 SET 0.5 0 0 0\0\n",
        b"\0\n",
        b"\0\0\0 ZERO\n",
        b"ZERO\0*FFFF\n",
    ] {
        raw.send(line);
        let (code, text) = refused(raw.reply());
        assert_eq!(code, "PARSE", "{:?}", String::from_utf8_lossy(line));
        assert!(text.contains("0x00"), "{text}");
    }
    assert_untouched(&mut b, &mut raw, mark);
}

/// What the (fixed) firmware answers to a line of random bytes: `None` for a blank line.
/// Lines a valid command could come from are never generated (see `random_line`).
fn expected_code_for(line: &[u8]) -> Option<&'static [&'static str]> {
    let body: Vec<u8> = line.iter().copied().filter(|&b| b != b'\r').collect();
    if body.len() > 63 {
        return Some(&["LONG"]);
    }
    if body.iter().any(|&b| !(0x20..=0x7E).contains(&b)) {
        return Some(&["PARSE"]);
    }
    if body.contains(&b'*') {
        return Some(&["CRC"]);
    }
    if body.iter().all(|&b| b == b' ') {
        return None;
    }
    Some(&["PARSE", "UNKNOWN", "RANGE", "LIMIT"])
}

/// Could this line be taken as a valid command? (A verb at the start, or a checksum that fits.)
fn might_be_valid(line: &[u8]) -> bool {
    let body: Vec<u8> = line.iter().copied().filter(|&b| b != b'\r').collect();
    if let Some(star) = body.iter().rposition(|&b| b == b'*') {
        let hex = &body[star + 1..];
        if hex.len() == 4 && hex.iter().all(u8::is_ascii_hexdigit) {
            let given = u16::from_str_radix(std::str::from_utf8(hex).unwrap(), 16).unwrap();
            if given == crc16(&body[..star]) {
                return true;
            }
        }
    }
    let text = String::from_utf8_lossy(&body).to_ascii_uppercase();
    let mut words = text.split(' ').filter(|w| !w.is_empty());
    let mut first = words.next();
    if first.is_some_and(|w| w.bytes().all(|b| b.is_ascii_digit())) {
        first = words.next();
    }
    matches!(first, Some("ID" | "PING" | "SET" | "ZERO" | "WDOG"))
}

/// A random line sent and not yet answered: its bytes on the wire, the line, the ERR codes
/// it may get (`None`: blank, no reply).
type InFlight = (usize, Vec<u8>, Option<&'static [&'static str]>);

fn random_line(rng: &mut impl Rng) -> Vec<u8> {
    const PIECES: [&[u8]; 12] = [
        b"SET", b"set", b"PING", b"ID", b"WDOG", b"ZERO", b"*", b" ", b"0.5", b"-", b"65535", b"\r",
    ];
    let len = match rng.random_range(0..100) {
        0..=69 => rng.random_range(0..24),
        70..=94 => rng.random_range(24..64),
        _ => rng.random_range(64..140),
    };
    loop {
        let mut line = Vec::with_capacity(len + 8);
        while line.len() < len {
            match rng.random_range(0..10) {
                0..=5 => line.push(rng.random_range(0x20..0x7F)),
                6 => line.push(rng.random_range(0..=255)),
                7 => line.push(0),
                _ => line.extend_from_slice(PIECES[rng.random_range(0..PIECES.len())]),
            }
        }
        line.retain(|&b| b != b'\n');
        if !might_be_valid(&line) {
            return line;
        }
    }
}

/// 100 000 random lines (NUL and other control bytes, bytes above 0x7F, stray `*`, verbs and
/// numbers, overlong ones), each answered with one clear ERR, no reset, no output change. At
/// 115200 baud that is several minutes of simulated time (every line gets a reply of 16 to 80
/// bytes); HIL_RANDOM_LINES sets another count for a quick run by hand.
#[test]
fn a_hundred_thousand_random_lines_get_clear_errors_and_change_nothing() {
    let lines: usize = std::env::var("HIL_RANDOM_LINES")
        .ok()
        .map(|v| v.parse().expect("HIL_RANDOM_LINES is a count"))
        .unwrap_or(100_000);
    let (mut b, mut raw, mark) = holding_board();
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(12);
    // Lines in flight (sent, not yet answered): (bytes, expected codes or None when blank).
    let mut in_flight: std::collections::VecDeque<InFlight> = Default::default();
    let mut bytes_in_flight = 0usize;
    let (mut sent, mut answered) = (0usize, 0usize);
    let mut next = random_line(&mut rng);
    let started = Instant::now();
    let mut batch = Vec::new();
    let mut heartbeat_due = false;
    while answered < lines {
        // A valid PING every 1000 lines, alone on the wire: the firmware still holds the currents,
        // and its watchdog (which random lines never feed) is fed.
        if heartbeat_due && in_flight.is_empty() {
            heartbeat_due = false;
            let values = ok(raw.command("8 PING"), "PING");
            assert_eq!(values, HELD, "after {answered} random lines");
            if answered % 20_000 == 0 {
                eprintln!(
                    "{answered} random lines, {:.0} s",
                    started.elapsed().as_secs_f64()
                );
            }
        }
        // Keep at most the firmware's 63-byte receive buffer unanswered, as a host waiting for
        // replies does (an overlong line goes alone); the UART has no flow control.
        batch.clear();
        while sent < lines && !heartbeat_due {
            let n = next.len() + 1;
            if bytes_in_flight != 0 && bytes_in_flight + n > 63 {
                break;
            }
            let code = expected_code_for(&next);
            batch.extend_from_slice(&next);
            batch.push(b'\n');
            bytes_in_flight += n;
            in_flight.push_back((n, std::mem::take(&mut next), code));
            sent += 1;
            next = random_line(&mut rng);
        }
        if !batch.is_empty() {
            raw.send(&batch);
        }
        // Blank lines are answered by nothing: the firmware drops them at once.
        while in_flight.front().is_some_and(|(_, _, c)| c.is_none()) {
            let (n, _, _) = in_flight.pop_front().unwrap();
            bytes_in_flight -= n;
            answered += 1;
            heartbeat_due |= answered % 1000 == 0;
        }
        let Some((n, line, codes)) = in_flight.pop_front() else {
            continue;
        };
        bytes_in_flight -= n;
        answered += 1;
        heartbeat_due |= answered % 1000 == 0;
        let reply = raw
            .line_until(Instant::now() + board::DEADLINE)
            .unwrap_or_else(|| {
                panic!(
                    "no reply to random line {answered}: {:?}",
                    String::from_utf8_lossy(&line)
                )
            });
        let parsed = parse_device_line(&reply).unwrap_or_else(|e| {
            panic!(
                "random line {answered} {:?}: unreadable reply {:?}: {e}",
                String::from_utf8_lossy(&line),
                String::from_utf8_lossy(&reply)
            )
        });
        match parsed {
            DeviceLine::Refused { code, .. } if codes.unwrap().contains(&code.as_str()) => {}
            other => panic!(
                "random line {answered} {:?}: expected ERR {:?}, got {other:?}",
                String::from_utf8_lossy(&line),
                codes.unwrap()
            ),
        }
    }
    assert!(in_flight.is_empty() || in_flight.iter().all(|(_, _, c)| c.is_none()));
    let wall = started.elapsed();
    b.refresh();
    let sim_ns = b.events.last().unwrap().t_ns - b.events[mark].t_ns;
    eprintln!(
        "{lines} random lines: {:.1} s simulated, {:.1} s wall",
        sim_ns as f64 / 1e9,
        wall.as_secs_f64()
    );
    assert_untouched(&mut b, &mut raw, mark);
}

// ---- the host side ---------------------------------------------------------------------------

#[test]
fn a_driver_that_restarts_mid_run_reconnects() {
    let mut b = Board::start(Speed::Realtime);
    b.wait_booted();
    // 1. A driver that ends normally: dropping it zeroes the coils.
    {
        let mut coils = SerialCoils::open(&b.settings(), 0.8).expect("first handshake");
        coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).expect("SET");
        b.wait_outputs("+x on", |o| o.enable && o.codes[0] > ZERO_CODE);
    }
    b.wait_outputs("zero after the driver dropped", all_zero);
    // 2. A host program killed mid-run, holding currents (and maybe mid-line): the firmware's
    // watchdog zeroes the coils, and the next driver shakes hands over whatever is left.
    let mut cli = std::process::Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args([
            "coils",
            "--port",
            &b.pty,
            "--currents",
            "0,0.3,0,0",
            "--hold-s",
            "600",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start microsteer coils");
    b.wait_outputs("-x on from the CLI", |o| o.enable && o.codes[1] > ZERO_CODE);
    b.refresh();
    let before_kill = b.events.len();
    cli.kill().expect("kill the CLI");
    cli.wait().expect("reap the CLI");
    b.wait_for("the watchdog to zero the coils", before_kill, |ev| {
        tx_lines(ev)
            .iter()
            .any(|l| l.starts_with("! WDOG"))
            .then_some(())
    });
    b.wait_outputs("zero after the watchdog", all_zero);
    let mut coils = SerialCoils::open(&b.settings(), 0.8).expect("handshake after the crash");
    assert_eq!(coils.ping().expect("ping"), Currents::ZERO);
    coils
        .apply(&Currents([0.0, 0.0, 0.1, 0.0]))
        .expect("SET after reconnecting");
    b.wait_outputs("+y on", |o| o.enable && o.codes[2] > ZERO_CODE);
    coils.safe_off().expect("safe off");
    b.wait_outputs("zero at the end", all_zero);
    b.refresh();
    assert_eq!(boots(&b.events), 1);
}

#[test]
fn the_cli_applies_holds_with_heartbeats_and_zeroes() {
    let mut b = Board::start(Speed::Realtime);
    b.wait_booted();
    let out = microsteer(&[
        "coils",
        "--port",
        &b.pty,
        "--currents",
        "0.2,0,-0.1,0",
        "--hold-s",
        "1.5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("zeroed"), "{stdout}");
    b.refresh();
    let o = outputs(&b.events);
    assert!(all_zero(&o), "{o:?}");
    let on = b.events.iter().find_map(|e| match e.kind {
        Kind::Enable(true) => Some(e.t_ns),
        _ => None,
    });
    assert!(on.is_some(), "the coils were never on");
    // Held by heartbeats: no watchdog trip during the 1.5 s hold.
    assert!(!tx_lines(&b.events).iter().any(|l| l.starts_with("! WDOG")));
    let peak = b
        .events
        .iter()
        .filter_map(|e| match e.kind {
            Kind::Dac {
                channel: 0, code, ..
            } => Some(i32::from(code)),
            _ => None,
        })
        .max()
        .unwrap();
    assert!((peak - expected_code(0.2)).abs() <= 1, "{peak}");
    let out = microsteer(&["coils", "--port", &b.pty, "--zero"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn without_a_dac_the_board_says_so_and_never_enables() {
    let mut b = Board::start_with(Speed::Max, &["--no-dac"]);
    let banner = b.wait_booted();
    assert!(banner.contains("dac=missing"), "{banner}");
    let mut raw = Raw::open(&b.pty);
    let (code, _) = refused(raw.command("1 SET 0.1 0 0 0"));
    assert_eq!(code, "DAC");
    assert_eq!(ok(raw.command("2 PING"), "PING"), ["0.0000"; 4]);
    ok(raw.command("3 ZERO"), "ZERO");
    b.refresh();
    assert!(!b.events.iter().any(|e| e.kind == Kind::Enable(true)));
}
