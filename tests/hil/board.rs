//! The simulated board: starts `microsteer-hil` (tests/hil/harness.c) on the firmware's ELF,
//! reads its log of DAC codes, enable line and UART lines with their simulated times, and opens
//! its pseudo-terminal like a serial port.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use microsteer::config::SerialConfig;
use microsteer::rig::serial_coils::{crc16, parse_device_line, DeviceLine};
use serialport::{ClearBuffer, SerialPort, TTYPort};

/// Longest wait for anything the simulated board should do [s]: generous, since the machine
/// may be shared; the tests wait for conditions, this only bounds a test that would hang.
pub const DEADLINE: Duration = Duration::from_secs(120);

/// The documented scaling (firmware/README.md, "Scaling"): 5 V / 4096 codes * 0.4 A/V [A].
pub const AMPS_PER_CODE: f64 = 5.0 / 4096.0 * 0.4;
/// The DAC code of zero current.
pub const ZERO_CODE: u16 = 2048;

/// The paths `make hil` gives; a test without them fails and says how to run it.
fn required_env(name: &str) -> PathBuf {
    match std::env::var_os(name) {
        Some(p) if std::path::Path::new(&p).exists() => PathBuf::from(p),
        Some(p) => panic!(
            "{name}={} does not exist: run `make hil` (it builds the firmware and the harness)",
            PathBuf::from(p).display()
        ),
        None => panic!(
            "{name} is not set: the HIL tests run through `make hil`, which builds the firmware \
             (target/firmware/microsteer_coils.elf) and the simavr harness (target/hil/microsteer-hil)"
        ),
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Speed {
    /// Simulated time never runs ahead of the wall clock, as a real board.
    Realtime,
    /// As fast as the host runs simavr.
    Max,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    Dac {
        channel: usize,
        code: u16,
        power_down: u8,
    },
    DacConfig(String),
    DacError(String),
    Enable(bool),
    Led(bool),
    RxStart,
    RxEnd,
    /// A line from the firmware; `end_ns` is when its last stop bit ends.
    Tx {
        end_ns: u64,
        text: String,
    },
    Crash(String),
}

#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    pub t_ns: u64,
    pub kind: Kind,
}

fn parse_event(line: &str) -> Option<Event> {
    if line.starts_with('#') || line.is_empty() {
        return None;
    }
    let (t, rest) = line.split_once(' ')?;
    let t_ns: u64 = t.parse().ok()?;
    let (what, args) = rest.split_once(' ').unwrap_or((rest, ""));
    let kind = match what {
        "dac" => {
            let mut w = args.split(' ');
            let channel = usize::from(w.next()?.as_bytes()[0] - b'A');
            let code = w.next()?.parse().ok()?;
            let power_down = w.next()?.parse().ok()?;
            Kind::Dac {
                channel,
                code,
                power_down,
            }
        }
        "dac_vref" | "dac_gain" => Kind::DacConfig(rest.to_string()),
        "dac_error" => Kind::DacError(args.to_string()),
        "enable" => Kind::Enable(args == "1"),
        "led" => Kind::Led(args == "1"),
        "rx_sol" => Kind::RxStart,
        "rx_eol" => Kind::RxEnd,
        "tx" => {
            let (end, text) = args.split_once(' ').unwrap_or((args, ""));
            Kind::Tx {
                end_ns: end.parse().ok()?,
                text: text.to_string(),
            }
        }
        "crash" => Kind::Crash(args.to_string()),
        _ => return None,
    };
    Some(Event { t_ns, kind })
}

/// What the board's outputs are after `events`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outputs {
    pub codes: [u16; 4],
    pub power_down: [u8; 4],
    pub enable: bool,
}

pub fn outputs(events: &[Event]) -> Outputs {
    let mut o = Outputs {
        codes: [0; 4],
        power_down: [0; 4],
        enable: false,
    };
    for e in events {
        match e.kind {
            Kind::Dac {
                channel,
                code,
                power_down,
            } => {
                o.codes[channel] = code;
                o.power_down[channel] = power_down;
            }
            Kind::Enable(on) => o.enable = on,
            _ => {}
        }
    }
    o
}

/// The lines the firmware sent, in order.
pub fn tx_lines(events: &[Event]) -> Vec<&str> {
    events
        .iter()
        .filter_map(|e| match &e.kind {
            Kind::Tx { text, .. } => Some(text.as_str()),
            _ => None,
        })
        .collect()
}

pub fn boots(events: &[Event]) -> usize {
    tx_lines(events)
        .iter()
        .filter(|l| l.starts_with("! BOOT"))
        .count()
}

pub struct Board {
    child: Child,
    pub pty: String,
    log: BufReader<std::fs::File>,
    partial: String,
    pub events: Vec<Event>,
    _dir: tempfile::TempDir,
}

impl Board {
    pub fn start(speed: Speed) -> Board {
        Board::start_with(speed, &[])
    }

    pub fn start_with(speed: Speed, extra: &[&str]) -> Board {
        let harness = required_env("HIL_HARNESS");
        let firmware = required_env("HIL_FIRMWARE");
        let dir = tempfile::tempdir().expect("temporary directory");
        let log_path = dir.path().join("board.log");
        let mut child = Command::new(&harness)
            .arg(&firmware)
            .arg("--log")
            .arg(&log_path)
            .arg("--speed")
            .arg(match speed {
                Speed::Realtime => "realtime",
                Speed::Max => "max",
            })
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", harness.display()));
        // simavr prints its own lines on stdout too; ours is `pty PATH`.
        let stdout = child.stdout.take().expect("harness stdout");
        let mut pty = None;
        for line in BufReader::new(stdout).lines() {
            let line = line.expect("harness stdout");
            if let Some(p) = line.strip_prefix("pty ") {
                pty = Some(p.to_string());
                break;
            }
        }
        let pty = pty.unwrap_or_else(|| panic!("the harness printed no `pty PATH` line"));
        let log = BufReader::new(std::fs::File::open(&log_path).expect("harness log"));
        Board {
            child,
            pty,
            log,
            partial: String::new(),
            events: Vec::new(),
            _dir: dir,
        }
    }

    /// Read what the harness has logged since the last call.
    pub fn refresh(&mut self) {
        let mut chunk = String::new();
        self.log
            .read_to_string(&mut chunk)
            .expect("read the harness log");
        self.partial.push_str(&chunk);
        if let Some(end) = self.partial.rfind('\n') {
            let complete: String = self.partial.drain(..=end).collect();
            self.events.extend(complete.lines().filter_map(parse_event));
        }
        if let Some(Event {
            kind: Kind::Crash(state),
            t_ns,
        }) = self.events.last()
        {
            panic!("the simulated CPU stopped (state {state}) at {t_ns} ns");
        }
        if let Ok(Some(status)) = self.child.try_wait() {
            panic!("the harness exited: {status}");
        }
    }

    /// Wait until `f` finds what it looks for in the log (from the event index `from` on).
    pub fn wait_for<T>(
        &mut self,
        what: &str,
        from: usize,
        mut f: impl FnMut(&[Event]) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + DEADLINE;
        loop {
            self.refresh();
            if let Some(v) = f(&self.events[from.min(self.events.len())..]) {
                return v;
            }
            assert!(
                Instant::now() < deadline,
                "gave up waiting for {what}; the log from event {from}: {:#?}",
                &self.events[from.min(self.events.len())..]
                    .iter()
                    .rev()
                    .take(40)
                    .collect::<Vec<_>>()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Wait for the boot banner, so the board listens.
    pub fn wait_booted(&mut self) -> String {
        self.wait_for("the boot banner", 0, |ev| {
            tx_lines(ev)
                .into_iter()
                .find(|l| l.starts_with("! BOOT"))
                .map(str::to_string)
        })
    }

    /// Wait until the DAC and the enable line are as `want` says.
    pub fn wait_outputs(&mut self, what: &str, want: impl Fn(&Outputs) -> bool) -> Outputs {
        self.wait_for(what, 0, |ev| {
            let o = outputs(ev);
            want(&o).then_some(o)
        })
    }

    /// The serial settings for the real driver on this board's port: generous timeouts, as
    /// the simulation may run slower than a real board on a busy machine.
    pub fn settings(&self) -> SerialConfig {
        SerialConfig {
            port: self.pty.clone(),
            baud: 115_200,
            reply_timeout_ms: 1000,
            open_timeout_ms: 20_000,
            heartbeat_ms: 100,
            firmware_watchdog_ms: 1000,
            safe_off_attempts: 3,
        }
    }

    /// A raw line connection, once the board has booted.
    pub fn raw(&mut self) -> Raw {
        self.wait_booted();
        Raw::open(&self.pty)
    }
}

impl Drop for Board {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The board's port opened by hand: lines in, lines out.
pub struct Raw {
    port: TTYPort,
    inbox: Vec<u8>,
}

impl Raw {
    pub fn open(path: &str) -> Raw {
        let port = serialport::new(path, 115_200)
            .timeout(Duration::from_millis(20))
            .open_native()
            .unwrap_or_else(|e| panic!("open {path}: {e}"));
        port.clear(ClearBuffer::Input).expect("flush");
        Raw {
            port,
            inbox: Vec::new(),
        }
    }

    pub fn send(&mut self, bytes: &[u8]) {
        self.port.write_all(bytes).expect("write to the board");
    }

    /// `body*CRC\n`.
    pub fn send_framed(&mut self, body: &str) {
        self.send(framed(body.as_bytes()).as_slice());
    }

    /// The next line from the board (without "\r\n"), or `None` at `deadline`.
    pub fn line_until(&mut self, deadline: Instant) -> Option<Vec<u8>> {
        loop {
            if let Some(pos) = self.inbox.iter().position(|&b| b == b'\n') {
                let mut line: Vec<u8> = self.inbox.drain(..=pos).collect();
                line.pop();
                if line.last() == Some(&b'\r') {
                    line.pop();
                }
                return Some(line);
            }
            if Instant::now() >= deadline {
                return None;
            }
            let mut buf = [0u8; 1024];
            match self.port.read(&mut buf) {
                Ok(n) => self.inbox.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("read from the board: {e}"),
            }
        }
    }

    pub fn line(&mut self) -> Vec<u8> {
        self.line_until(Instant::now() + DEADLINE)
            .expect("a line from the board in time")
    }

    /// The next line, checked (printable, CRC) by the driver's own parser.
    pub fn reply(&mut self) -> DeviceLine {
        let raw = self.line();
        parse_device_line(&raw).unwrap_or_else(|e| {
            panic!(
                "unreadable line from the firmware: {e}: {:?}",
                String::from_utf8_lossy(&raw)
            )
        })
    }

    /// Send `body` framed and return its reply, skipping nothing: the next line must be it.
    pub fn command(&mut self, body: &str) -> DeviceLine {
        self.send_framed(body);
        self.reply()
    }
}

pub fn framed(body: &[u8]) -> Vec<u8> {
    let mut line = body.to_vec();
    line.extend_from_slice(format!("*{:04X}\n", crc16(body)).as_bytes());
    line
}

/// `OK` values of a reply, or a panic naming what came instead.
pub fn ok(line: DeviceLine, verb: &str) -> Vec<String> {
    match line {
        DeviceLine::Ok {
            verb: v, values, ..
        } if v == verb => values,
        other => panic!("expected OK {verb}, got {other:?}"),
    }
}

/// The `ERR` code and text of a reply, or a panic naming what came instead.
pub fn refused(line: DeviceLine) -> (String, String) {
    match line {
        DeviceLine::Refused { code, text, .. } => (code, text),
        other => panic!("expected an ERR reply, got {other:?}"),
    }
}
