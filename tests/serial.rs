//! `SerialCoils` against a fake firmware on the other end of a pseudo-terminal pair.
//!
//! The fake device is written here from the protocol description (`firmware/README.md`), with
//! its own checksum code (table driven, where the driver's is bitwise), so a mistake in the
//! driver's encoder or parser makes these tests fail instead of agreeing with itself.
//!
//! The driver's timeouts are real time (`serialport` reads with a timeout), so the settings
//! that expect answers are generous: a busy machine that delays the fake's reply by a second
//! still passes. Only what is meant to time out (a silent device) uses short timeouts, and no
//! test asserts how long anything took.

use std::io::{Read, Write};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use microsteer::config::SerialConfig;
use microsteer::physics::Currents;
use microsteer::rig::serial_coils::SerialCoils;
use microsteer::rig::{CoilDriver, RigError, RigErrorKind};
use serialport::{SerialPort, TTYPort};

use crate::support::wait_until;

// ---- the fake firmware -------------------------------------------------------------------

const STEP_A: f64 = 0.000488;

/// CRC-16/CCITT-FALSE, table driven.
fn crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    for (i, slot) in table.iter_mut().enumerate() {
        let mut v = (i as u16) << 8;
        for _ in 0..8 {
            v = if v & 0x8000 != 0 {
                (v << 1) ^ 0x1021
            } else {
                v << 1
            };
        }
        *slot = v;
    }
    table
}

fn crc(bytes: &[u8]) -> u16 {
    let table = crc_table();
    bytes.iter().fold(0xFFFF, |c: u16, &b| {
        (c << 8) ^ table[usize::from((c >> 8) as u8 ^ b)]
    })
}

/// How the fake device behaves; the test may change it while the session runs.
struct Device {
    name: String,
    protocol: u32,
    limit_a: f64,
    watchdog_ms: u64,
    applied: [f64; 4],
    last_valid: Instant,
    /// Read lines but never answer.
    silent: bool,
    /// Close the device end.
    close: bool,
    /// Answer SET with ERR.
    nak_set: bool,
    /// Corrupt one character of the next this many replies (after the checksum is computed).
    corrupt_replies: u32,
    /// Apply this much more than asked, and say so.
    echo_offset_a: f64,
    /// Leave this many ZERO commands unanswered (they still zero the coils).
    ignore_zero: u32,
    /// Raw bytes to send before the next reply.
    inject: Vec<Vec<u8>>,
    /// Raw bytes to send now, unasked.
    unsolicited: Vec<Vec<u8>>,
    /// How many of the `unsolicited` messages have been written to the port so far.
    unsolicited_written: usize,
    /// Until then, swallow everything (a booting Uno), then announce `! BOOT`.
    booting_until: Option<Instant>,
    /// Every line received, without its line end.
    received: Vec<String>,
    watchdog_events: u32,
}

impl Device {
    fn new() -> Device {
        Device {
            name: "microsteer-coils".into(),
            protocol: 1,
            limit_a: 0.8,
            watchdog_ms: 1000,
            applied: [0.0; 4],
            last_valid: Instant::now(),
            silent: false,
            close: false,
            nak_set: false,
            corrupt_replies: 0,
            echo_offset_a: 0.0,
            ignore_zero: 0,
            inject: Vec::new(),
            unsolicited: Vec::new(),
            unsolicited_written: 0,
            booting_until: None,
            received: Vec::new(),
            watchdog_events: 0,
        }
    }

    fn verbs(&self) -> Vec<String> {
        self.received
            .iter()
            .filter_map(|l| {
                let body = l.rsplit_once('*').map_or(l.as_str(), |(b, _)| b);
                body.split(' ').nth(1).map(str::to_string)
            })
            .collect()
    }

    fn count(&self, verb: &str) -> usize {
        self.verbs().iter().filter(|v| *v == verb).count()
    }

    fn frame(&mut self, body: String) -> Vec<u8> {
        let mut line = format!("{body}*{:04X}\r\n", crc(body.as_bytes())).into_bytes();
        if self.corrupt_replies > 0 && !body.starts_with('!') {
            self.corrupt_replies -= 1;
            // Turn one digit of the content into another: the checksum no longer fits.
            if let Some(i) = line.iter().position(|b| b.is_ascii_digit()) {
                line[i] = if line[i] == b'9' { b'8' } else { line[i] + 1 };
            }
        }
        line
    }

    /// The reply to one command line, if any.
    fn handle(&mut self, line: &str) -> Option<String> {
        self.received.push(line.to_string());
        let (body, check) = match line.rsplit_once('*') {
            Some((b, c)) => (b, Some(c)),
            None => (line, None),
        };
        let words: Vec<&str> = body.split_whitespace().collect();
        let seq = match words.first() {
            Some(w) if w.bytes().all(|b| b.is_ascii_digit()) => (*w).to_string(),
            _ => "-".to_string(),
        };
        if let Some(c) = check {
            if u16::from_str_radix(c, 16).ok() != Some(crc(body.as_bytes())) {
                return Some(format!("{seq} ERR CRC"));
            }
        }
        let args: &[&str] = if seq == "-" { &words } else { &words[1..] };
        let verb = args.first().copied().unwrap_or("");
        let reply = match verb {
            "ID" => format!(
                "{seq} OK ID name={} version=0.9-fake protocol={} limit_a={:.4} step_a={STEP_A} watchdog_ms={}",
                self.name, self.protocol, self.limit_a, self.watchdog_ms
            ),
            "PING" => format!("{seq} OK PING {}", self.applied_text()),
            "ZERO" => {
                self.applied = [0.0; 4];
                if self.ignore_zero > 0 {
                    self.ignore_zero -= 1;
                    self.last_valid = Instant::now();
                    return None;
                }
                format!("{seq} OK ZERO")
            }
            "WDOG" => match args.get(1).and_then(|v| v.parse::<u64>().ok()) {
                Some(ms) if (20..=60_000).contains(&ms) => {
                    self.watchdog_ms = ms;
                    format!("{seq} OK WDOG {ms}")
                }
                _ => return Some(format!("{seq} ERR RANGE")),
            },
            "SET" => {
                if self.nak_set {
                    return Some(format!("{seq} ERR DAC no answer from the DAC"));
                }
                let values: Vec<f64> = args[1..].iter().filter_map(|v| v.parse().ok()).collect();
                if values.len() != 4 || args.len() != 5 {
                    return Some(format!("{seq} ERR PARSE"));
                }
                if let Some(i) = values.iter().position(|v| v.abs() > self.limit_a) {
                    return Some(format!("{seq} ERR LIMIT {i} {}", values[i]));
                }
                for (slot, v) in self.applied.iter_mut().zip(&values) {
                    *slot = (v / STEP_A).round() * STEP_A + self.echo_offset_a;
                }
                format!("{seq} OK SET {}", self.applied_text())
            }
            other => return Some(format!("{seq} ERR UNKNOWN {other}")),
        };
        self.last_valid = Instant::now();
        Some(reply)
    }

    fn applied_text(&self) -> String {
        self.applied
            .iter()
            .map(|a| format!("{a:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A fake firmware thread on the master end; the driver gets the slave end.
struct FakeDevice {
    state: Arc<Mutex<Device>>,
    thread: Option<JoinHandle<()>>,
    slave: Option<TTYPort>,
}

impl FakeDevice {
    fn start(setup: impl FnOnce(&mut Device)) -> FakeDevice {
        let (mut master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
        let mut device = Device::new();
        setup(&mut device);
        let state = Arc::new(Mutex::new(device));
        let shared = state.clone();
        master
            .set_timeout(Duration::from_millis(2))
            .expect("timeout");
        let thread = std::thread::spawn(move || {
            let mut inbox = Vec::new();
            let mut buf = [0u8; 256];
            loop {
                let mut out: Vec<Vec<u8>> = Vec::new();
                let unsolicited;
                {
                    let mut d = shared.lock().unwrap();
                    if d.close {
                        return; // drops the master end
                    }
                    out.append(&mut d.unsolicited);
                    unsolicited = out.len();
                    if let Some(until) = d.booting_until {
                        if Instant::now() >= until {
                            d.booting_until = None;
                            out.push(
                                d.frame("! BOOT name=microsteer-coils version=0.9-fake".into()),
                            );
                        }
                    }
                    // The watchdog: zero and report when armed and starved.
                    let armed = d.applied.iter().any(|a| *a != 0.0);
                    if armed && d.last_valid.elapsed() > Duration::from_millis(d.watchdog_ms) {
                        d.applied = [0.0; 4];
                        d.watchdog_events += 1;
                        let ms = d.watchdog_ms;
                        out.push(d.frame(format!("! WDOG {ms}")));
                    }
                }
                for bytes in out {
                    if master.write_all(&bytes).is_err() {
                        return;
                    }
                }
                if unsolicited > 0 {
                    shared.lock().unwrap().unsolicited_written += unsolicited;
                }
                match master.read(&mut buf) {
                    Ok(0) => return,
                    Ok(n) => inbox.extend_from_slice(&buf[..n]),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(_) => return, // the driver end is gone
                }
                while let Some(pos) = inbox.iter().position(|&b| b == b'\n') {
                    let raw: Vec<u8> = inbox.drain(..=pos).collect();
                    let line = String::from_utf8_lossy(&raw).trim_end().to_string();
                    let mut d = shared.lock().unwrap();
                    if d.booting_until.is_some() {
                        continue;
                    }
                    let reply = d.handle(&line);
                    let mut bytes: Vec<u8> = d.inject.drain(..).flatten().collect();
                    if !d.silent {
                        if let Some(reply) = reply {
                            bytes.extend(d.frame(reply));
                        }
                    }
                    drop(d);
                    if !bytes.is_empty() && master.write_all(&bytes).is_err() {
                        return;
                    }
                }
            }
        });
        FakeDevice {
            state,
            thread: Some(thread),
            slave: Some(slave),
        }
    }

    fn device(&self) -> MutexGuard<'_, Device> {
        self.state.lock().unwrap()
    }

    /// The driver's end of the pair.
    fn take_port(&mut self) -> Box<dyn SerialPort> {
        Box::new(self.slave.take().expect("port taken once"))
    }

    /// Stop the device thread and close its end.
    fn close(&mut self) {
        self.device().close = true;
        if let Some(t) = self.thread.take() {
            t.join().expect("device thread");
        }
    }
}

impl Drop for FakeDevice {
    fn drop(&mut self) {
        if let Ok(mut d) = self.state.lock() {
            d.close = true;
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The firmware watchdog the settings configure [ms].
const WATCHDOG_MS: u32 = 5000;

/// Settings for a device that answers: every timeout far beyond a reply's round trip on a
/// loaded machine (the reply timeout must stay below the watchdog).
fn settings() -> SerialConfig {
    SerialConfig {
        port: String::new(),
        baud: 115_200,
        reply_timeout_ms: 2000,
        open_timeout_ms: 20_000,
        heartbeat_ms: 40,
        firmware_watchdog_ms: WATCHDOG_MS,
        safe_off_attempts: 3,
    }
}

fn open(fake: &mut FakeDevice) -> SerialCoils {
    open_with(fake, &settings())
}

fn open_with(fake: &mut FakeDevice, settings: &SerialConfig) -> SerialCoils {
    SerialCoils::with_port(fake.take_port(), settings, 0.8).expect("handshake")
}

fn kind(result: Result<impl std::fmt::Debug, RigError>) -> RigErrorKind {
    result.expect_err("an error").kind()
}

fn framed(body: &str) -> Vec<u8> {
    format!("{body}*{:04X}\r\n", crc(body.as_bytes())).into_bytes()
}

// ---- the tests ---------------------------------------------------------------------------

#[test]
fn fake_device_checksum_is_ccitt_false() {
    assert_eq!(crc(b"123456789"), 0x29B1);
}

#[test]
fn a_normal_session_identifies_applies_echoes_and_zeroes() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    let id = coils.identity().clone();
    assert_eq!(id.name, "microsteer-coils");
    assert_eq!(id.version, "0.9-fake");
    assert_eq!(
        id.watchdog_ms, WATCHDOG_MS,
        "the configured watchdog was set"
    );
    assert!((coils.limit_a() - 0.8).abs() < 1e-12);
    assert_eq!(fake.device().verbs(), ["ID", "WDOG", "ZERO"]);

    let wanted = Currents([0.1, 0.0, 0.25, -0.05]);
    coils.apply(&wanted).unwrap();
    let applied = coils.applied();
    for (a, w) in applied.0.iter().zip(&wanted.0) {
        assert!((a - w).abs() <= STEP_A, "{applied:?} vs {wanted:?}");
    }
    {
        let d = fake.device();
        let set = d.received.last().unwrap().clone();
        // `seq SET a b c d*CRC`, checked with the fake's own CRC.
        let (body, check) = set.rsplit_once('*').unwrap();
        assert_eq!(
            u16::from_str_radix(check, 16).unwrap(),
            crc(body.as_bytes())
        );
        let words: Vec<&str> = body.split(' ').collect();
        assert_eq!(
            &words[1..],
            ["SET", "0.1000", "0.0000", "0.2500", "-0.0500"]
        );
        assert!((d.applied[2] - 0.25).abs() <= STEP_A);
    }
    // Sequence numbers rise with every command.
    let seqs: Vec<u32> = fake
        .device()
        .received
        .iter()
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");

    coils.safe_off().unwrap();
    assert_eq!(coils.applied(), Currents::ZERO);
    assert_eq!(fake.device().applied, [0.0; 4]);
    assert_eq!(fake.device().verbs().last().unwrap(), "ZERO");
    assert_eq!(fake.device().watchdog_events, 0);
}

#[test]
fn out_of_range_or_non_finite_currents_are_refused_before_sending() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    let before = fake.device().received.len();
    for bad in [
        Currents([0.81, 0.0, 0.0, 0.0]),
        Currents([0.0, -0.9, 0.0, 0.0]),
        Currents([0.0, 0.0, f64::NAN, 0.0]),
        Currents([0.0, 0.0, 0.0, f64::INFINITY]),
    ] {
        assert_eq!(kind(coils.apply(&bad)), RigErrorKind::Limit, "{bad:?}");
    }
    assert_eq!(fake.device().applied, [0.0; 4]);
    // The limit itself is allowed. Its reply means the device has read everything sent
    // before it: the refused commands would be there, and only this SET is.
    coils.apply(&Currents([0.8, 0.0, 0.0, -0.8])).unwrap();
    let d = fake.device();
    assert_eq!(d.received.len(), before + 1, "nothing else was sent");
    assert_eq!(d.verbs().last().unwrap(), "SET");
}

#[test]
fn a_lower_firmware_limit_is_enforced_and_a_higher_one_refused() {
    let mut fake = FakeDevice::start(|d| d.limit_a = 0.5);
    let mut coils = open(&mut fake);
    assert!((coils.limit_a() - 0.5).abs() < 1e-12);
    let before = fake.device().received.len();
    assert_eq!(
        kind(coils.apply(&Currents([0.6, 0.0, 0.0, 0.0]))),
        RigErrorKind::Limit
    );
    assert_eq!(fake.device().received.len(), before);

    let mut fake = FakeDevice::start(|d| d.limit_a = 1.2);
    let err = SerialCoils::with_port(fake.take_port(), &settings(), 0.8).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Limit);
    assert!(matches!(err, RigError::FirmwareLimit { .. }), "{err}");
    assert!(err.to_string().contains("1.2"), "{err}");
    assert!(!fake.device().verbs().contains(&"SET".to_string()));
}

#[test]
fn wrong_firmware_or_protocol_is_refused_on_open() {
    let mut fake = FakeDevice::start(|d| d.name = "grbl".into());
    let err = SerialCoils::with_port(fake.take_port(), &settings(), 0.8).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Protocol);
    assert!(err.to_string().contains("grbl"), "{err}");

    let mut fake = FakeDevice::start(|d| d.protocol = 2);
    let err = SerialCoils::with_port(fake.take_port(), &settings(), 0.8).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Protocol);
}

#[test]
fn open_waits_for_a_board_that_resets_when_the_port_opens() {
    let mut fake = FakeDevice::start(|d| {
        d.booting_until = Some(Instant::now() + Duration::from_millis(150));
    });
    // `ID` is repeated every reply timeout while the board boots: a short one (a late answer
    // only means one more probe), within a generous open timeout.
    let coils = open_with(
        &mut fake,
        &SerialConfig {
            reply_timeout_ms: 50,
            ..settings()
        },
    );
    assert_eq!(coils.identity().name, "microsteer-coils");
    // The probes sent while it booted were lost; one got through.
    assert!(fake.device().count("ID") >= 1);
}

#[test]
fn a_silent_device_times_out_on_open() {
    let mut fake = FakeDevice::start(|d| d.silent = true);
    // Nothing will answer, so short timeouts cost nothing here.
    let short = SerialConfig {
        reply_timeout_ms: 50,
        open_timeout_ms: 1000,
        ..settings()
    };
    let err = SerialCoils::with_port(fake.take_port(), &short, 0.8).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Timeout, "{err}");
    assert!(err.to_string().contains("1000 ms"), "{err}");
    assert!(fake.device().count("ID") >= 2, "ID was repeated");
}

#[test]
fn a_corrupted_reply_is_a_protocol_error() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    fake.device().corrupt_replies = 1;
    let err = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Protocol);
    assert!(err.to_string().contains("checksum"), "{err}");
    // The link recovers: the next command goes through (the state was unknown, so SET again).
    coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap();
    assert_eq!(fake.device().count("SET"), 2);
}

#[test]
fn a_nak_is_a_protocol_error_naming_the_firmware_reason() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    fake.device().nak_set = true;
    let err = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Protocol);
    assert!(err.to_string().contains("ERR DAC"), "{err}");
}

#[test]
fn an_echo_that_differs_from_the_request_is_a_protocol_error() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    fake.device().echo_offset_a = 0.01;
    let err = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Protocol);
    assert!(err.to_string().contains("applied"), "{err}");
}

#[test]
fn a_device_that_stops_answering_times_out() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    fake.device().silent = true;
    let sets = fake.device().count("SET");
    let err = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Timeout, "{err}");
    assert!(err.to_string().contains("2000 ms"), "{err}");
    // It was sent and went unanswered (the driver waited for it, it did not fail at once).
    assert_eq!(fake.device().count("SET"), sets + 1);
}

#[test]
fn a_closed_device_end_is_a_disconnect() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    fake.close();
    assert_eq!(
        kind(coils.apply(&Currents([0.2, 0.0, 0.0, 0.0]))),
        RigErrorKind::Disconnected
    );
    assert_eq!(kind(coils.safe_off()), RigErrorKind::Disconnected);
}

#[test]
fn late_replies_garbage_and_partial_lines_are_survived() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    // While waiting for a reply: a late reply to an old command and an unknown event are
    // skipped; the reply counts.
    fake.device().inject = vec![
        framed("1 OK PING 0.5000 0.0000 0.0000 0.0000"),
        framed("! HELLO"),
    ];
    coils.apply(&Currents([0.1, 0.0, 0.0, 0.0])).unwrap();
    assert_eq!(coils.stats().stale_lines, 1);

    // Between commands, unasked: a late reply, a line of garbage and half a line. All of it is
    // dropped when the next command starts.
    fake.device().unsolicited = vec![framed("2 OK ZERO"), b"\xff\xfe garbage\r\n7 OK SE".to_vec()];
    wait_until("the unasked lines to be written", || {
        (fake.device().unsolicited_written == 2).then_some(())
    });
    coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap();
    coils.apply(&Currents([0.3, 0.0, 0.0, 0.0])).unwrap();
    let stats = coils.stats();
    assert_eq!(
        (stats.stale_lines, stats.garbage_lines),
        (2, 1),
        "{stats:?}"
    );

    // Garbage as the reply itself: a protocol error, never a panic.
    for junk in [
        b"\x00\x01\x02\xff\r\n".to_vec(),
        vec![b'A'; 400],
        b"not a reply\r\n".to_vec(),
        b"5 OK SET 1 2 3 4*0000\r\n".to_vec(),
    ] {
        // Let the fake answer after the junk: the junk is read first.
        let mut d = fake.device();
        d.inject = vec![junk.clone()];
        d.silent = true;
        drop(d);
        let err = coils.apply(&Currents([0.4, 0.0, 0.0, 0.0])).unwrap_err();
        assert!(
            matches!(err.kind(), RigErrorKind::Protocol),
            "{:?}: {err}",
            String::from_utf8_lossy(&junk)
        );
        fake.device().silent = false;
        // And the next exchange works again.
        coils.apply(&Currents([0.0, 0.1, 0.0, 0.0])).unwrap();
    }
}

#[test]
fn heartbeats_keep_the_watchdog_quiet_and_silence_trips_it() {
    let mut fake = FakeDevice::start(|_| {});
    // A watchdog 25 heartbeats long: the loop below may be held up for most of a second on a
    // busy machine without starving it.
    let watchdog_ms = 1000;
    let mut coils = open_with(
        &mut fake,
        &SerialConfig {
            firmware_watchdog_ms: watchdog_ms,
            reply_timeout_ms: 500,
            ..settings()
        },
    );
    let held = Currents([0.3, 0.0, 0.0, 0.2]);
    // A loop alive at about 100 Hz (its pace, not a wait), always applying the same currents,
    // until eight heartbeats have gone out.
    while fake.device().count("PING") < 8 {
        coils.apply(&held).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    {
        let d = fake.device();
        assert_eq!(
            d.watchdog_events, 0,
            "the watchdog fired while the loop was alive"
        );
        assert_eq!(d.count("SET"), 1, "unchanged currents are not resent");
        assert!(d.applied[0] > 0.29);
    }
    assert!(coils.stats().heartbeats >= 8);

    // The loop stalls: the firmware zeroes the coils by itself and says so.
    wait_until("the firmware watchdog to fire", || {
        (fake.device().watchdog_events > 0).then_some(())
    });
    assert_eq!(fake.device().watchdog_events, 1);
    assert_eq!(fake.device().applied, [0.0; 4]);
    let err = coils.apply(&held).unwrap_err();
    assert!(
        matches!(err, RigError::WatchdogTripped { watchdog_ms: w, .. } if w == u64::from(watchdog_ms)),
        "{err}"
    );
    assert_eq!(err.kind(), RigErrorKind::Timeout);
    assert_eq!(coils.applied(), Currents::ZERO);
    // Reported once; the next apply commands the currents again.
    coils.apply(&held).unwrap();
    assert_eq!(fake.device().count("SET"), 2);
    coils.safe_off().unwrap();
}

#[test]
fn a_firmware_restart_is_reported_and_the_watchdog_set_again() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    coils.apply(&Currents([0.1, 0.0, 0.0, 0.0])).unwrap();
    {
        let mut d = fake.device();
        d.applied = [0.0; 4];
        d.watchdog_ms = 1000;
        d.inject = vec![framed("! BOOT name=microsteer-coils version=0.9-fake")];
    }
    // The BOOT line comes before the reply to this heartbeat-free apply of new currents.
    let first = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0]));
    let second = coils.apply(&Currents([0.2, 0.0, 0.0, 0.0]));
    let err = first
        .err()
        .or(second.err())
        .expect("the restart is reported");
    assert!(matches!(err, RigError::FirmwareRestarted { .. }), "{err}");
    assert_eq!(err.kind(), RigErrorKind::Disconnected);
    coils.apply(&Currents([0.2, 0.0, 0.0, 0.0])).unwrap();
    assert_eq!(
        fake.device().watchdog_ms,
        u64::from(WATCHDOG_MS),
        "WDOG was sent again"
    );
    assert_eq!(coils.stats().restarts, 1);
}

#[test]
fn safe_off_retries_until_the_firmware_confirms() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    coils.apply(&Currents([0.4, 0.0, 0.0, 0.0])).unwrap();
    let zeros_before = fake.device().count("ZERO");
    fake.device().ignore_zero = 2;
    coils.safe_off().unwrap();
    assert_eq!(fake.device().count("ZERO") - zeros_before, 3);
    assert_eq!(coils.applied(), Currents::ZERO);

    // Never confirmed: safe_off reports it after the configured attempts.
    coils.apply(&Currents([0.4, 0.0, 0.0, 0.0])).unwrap();
    let zeros_before = fake.device().count("ZERO");
    fake.device().ignore_zero = 10;
    assert_eq!(kind(coils.safe_off()), RigErrorKind::Timeout);
    assert_eq!(fake.device().count("ZERO") - zeros_before, 3);
}

#[test]
fn dropping_the_driver_zeroes_the_coils() {
    let mut fake = FakeDevice::start(|_| {});
    let mut coils = open(&mut fake);
    coils.apply(&Currents([0.0, 0.0, 0.3, 0.0])).unwrap();
    drop(coils);
    assert_eq!(fake.device().applied, [0.0; 4]);
    assert_eq!(fake.device().verbs().last().unwrap(), "ZERO");
}

#[test]
fn open_by_path_reports_a_missing_port_as_disconnected() {
    let settings = SerialConfig {
        port: "/dev/does-not-exist-microsteer".into(),
        ..settings()
    };
    let err = SerialCoils::open(&settings, 0.8).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Disconnected);
    assert!(err.to_string().contains("does-not-exist"), "{err}");
}

// ---- the CLI over the pseudo-terminal -----------------------------------------------------

fn microsteer(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run microsteer")
}

#[test]
fn cli_coils_pings_applies_and_zeroes_over_a_serial_port() {
    let fake = FakeDevice::start(|_| {});
    // The CLI opens the slave end by its path; the test keeps its own handle open meanwhile.
    let path = fake
        .slave
        .as_ref()
        .and_then(|p| p.name())
        .expect("pty path");
    let out = microsteer(&["coils", "--port", &path, "--ping"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("microsteer-coils 0.9-fake"), "{stdout}");
    assert!(stdout.contains("ping:"), "{stdout}");

    let out = microsteer(&[
        "coils",
        "--port",
        &path,
        "--currents",
        "0.1,0,-0.2,0",
        "--hold-s",
        "0.6",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("zeroed"), "{stdout}");
    let d = fake.device();
    assert_eq!(d.applied, [0.0; 4]);
    assert!(
        d.count("SET") >= 1 && d.count("PING") >= 1,
        "{:?}",
        d.verbs()
    );
    assert_eq!(d.watchdog_events, 0);
}

#[test]
fn cli_coils_refuses_bad_input_with_status_2_and_device_errors_with_1() {
    for (args, needle) in [
        (
            vec!["coils", "--port", "/dev/null", "--currents", "0.9,0,0,0"],
            "0.9",
        ),
        (
            vec!["coils", "--port", "/dev/null", "--currents", "0.1,0,0"],
            "4 currents",
        ),
        (vec!["coils", "--port", "/dev/null"], "required"),
        (
            vec!["coils", "--port", "/dev/null", "--ping", "--zero"],
            "cannot be used",
        ),
        (
            vec!["coils", "--port", "/dev/null", "--baud", "0", "--ping"],
            "serial.baud",
        ),
    ] {
        let out = microsteer(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    let out = microsteer(&[
        "coils",
        "--port",
        "/dev/does-not-exist-microsteer",
        "--ping",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open"));
}
