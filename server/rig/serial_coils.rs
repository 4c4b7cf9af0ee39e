//! [`SerialCoils`]: the real coil driver. Four coil currents go over a serial port to the Arduino
//! firmware in `firmware/microsteer_coils/`, which turns them into the analog command voltages of
//! four current amplifiers (the thesis used Elmo 'Whistle' servo controllers as current sources).
//!
//! Owns the wire protocol (encoder, line parser, identity) and the driver. Imports `serialport`;
//! nothing here is pure.
//!
//! # The protocol (version 1)
//!
//! Written down once, for people and for this code: `firmware/README.md`, section "Protocol"
//! (line format, sequence numbers, the CRC-16/CCITT-FALSE checksum, the commands, the `ERR`
//! codes and the `!` events). What this side adds: it always sends a sequence number and a
//! checksum, refuses any reply without a valid checksum, skips replies whose sequence number is
//! not the one it waits for, and checks the echo of every `SET`, so a command corrupted in a way
//! the firmware cannot see is still caught by the next reply.
//!
//! # The driver
//!
//! [`SerialCoils::open`] opens the port and shakes hands: it repeats `ID` until the firmware
//! answers (an Uno resets when its port opens), checks the name, the protocol version and that
//! the firmware's limit is not above the configured `coils.max_current_a`, sets the firmware's
//! watchdog to `serial.firmware_watchdog_ms` and zeroes the coils. The driver then refuses
//! currents beyond the smaller of the two limits before sending anything.
//!
//! [`CoilDriver::apply`] sends `SET` when the currents change and checks the echo; when they do
//! not, it sends nothing until `serial.heartbeat_ms` has passed, then a `PING` (which also checks
//! that the firmware still holds what was commanded). The control loop applies currents every
//! tick, so the firmware's watchdog stays quiet exactly as long as the loop is alive; nothing
//! runs in the background. [`CoilDriver::safe_off`] sends `ZERO` up to
//! `serial.safe_off_attempts` times. Every read has a timeout (`serial.reply_timeout_ms`).
//!
//! Error kinds: no reply in time -> `Timeout`; the port closed or failed -> `Disconnected`; a
//! corrupted, unexpected or refused (`ERR`) reply, or an echo that differs from the request ->
//! `Protocol`; a current beyond the limit, or a firmware limit above the configured one ->
//! `Limit`. A `! WDOG` event is returned once as [`RigError::WatchdogTripped`] (kind `Timeout`)
//! and a `! BOOT` as [`RigError::FirmwareRestarted`] (kind `Disconnected`).
//!
//! Long on purpose: the protocol (framing, CRC, sequence numbers), the
//! handshake, the watchdog feed and reconnect-with-safe-off belong together; splitting them
//! would spread one state machine over files.

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::config::{Config, SerialConfig};
use crate::physics::{CoilId, CurrentLimitError, Currents};
use crate::rig::{check_currents, CoilDriver, RigError};

/// The `name=` the firmware must report.
pub const FIRMWARE_NAME: &str = "microsteer-coils";
/// The protocol version this driver speaks (`protocol=` in the identity).
pub const PROTOCOL_VERSION: u32 = 1;
/// Longest line accepted from the firmware [bytes]; anything longer is garbage.
pub const MAX_LINE_BYTES: usize = 160;
/// Currents go over the wire with this many decimals, so a request is rounded by at most half
/// of [`WIRE_QUANTUM_A`].
const CURRENT_DECIMALS: usize = 4;
/// The smallest current step the wire format can express [A].
pub const WIRE_QUANTUM_A: f64 = 1e-4;

/// CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, MSB first, no final xor.
/// `crc16(b"123456789") == 0x29B1`.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &byte in bytes {
        crc ^= u16::from(byte) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// `body` with its checksum and line end: `body*XXXX\n`.
pub fn frame_line(body: &str) -> String {
    format!("{body}*{:04X}\n", crc16(body.as_bytes()))
}

/// A command to the firmware.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    /// `ID`: name, version, protocol, limit, DAC step, watchdog period.
    Identify,
    /// `PING`: heartbeat; the reply carries the applied currents.
    Ping,
    /// `SET i1 i2 i3 i4` [A], order `+x -x +y -y`.
    Set(Currents),
    /// `ZERO`.
    Zero,
    /// `WDOG ms`.
    SetWatchdog { period_ms: u32 },
}

impl Request {
    /// The verb on the wire, which the `OK` reply repeats.
    pub fn verb(&self) -> &'static str {
        match self {
            Request::Identify => "ID",
            Request::Ping => "PING",
            Request::Set(_) => "SET",
            Request::Zero => "ZERO",
            Request::SetWatchdog { .. } => "WDOG",
        }
    }

    /// The line without checksum and line end, e.g. `17 SET 0.1000 0.0000 0.2500 -0.0500`.
    pub fn body(&self, seq: u16) -> String {
        match self {
            Request::Set(c) => {
                let [a, b, c, d] = c.0.map(format_current);
                format!("{seq} SET {a} {b} {c} {d}")
            }
            Request::SetWatchdog { period_ms } => format!("{seq} WDOG {period_ms}"),
            other => format!("{seq} {}", other.verb()),
        }
    }
}

/// A current as it goes over the wire [A]: four decimals, never an exponent.
pub fn format_current(current_a: f64) -> String {
    format!("{current_a:.prec$}", prec = CURRENT_DECIMALS)
}

/// One checked line from the firmware.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceLine {
    /// `seq OK VERB values...`; `seq` is `None` for `-`.
    Ok {
        seq: Option<u16>,
        verb: String,
        values: Vec<String>,
    },
    /// `seq ERR CODE text...`.
    Refused {
        seq: Option<u16>,
        code: String,
        text: String,
    },
    /// `! WHAT values...`.
    Event { what: String, values: Vec<String> },
}

/// Why a line from the firmware was not accepted.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("byte 0x{byte:02X} at position {position} is not printable ASCII")]
    NotAscii { byte: u8, position: usize },
    #[error("no checksum (`*XXXX` at the end)")]
    NoChecksum,
    #[error("checksum `{found}` is not four hex digits")]
    BadChecksumFormat { found: String },
    #[error("checksum {found:04X} does not match the content ({computed:04X})")]
    ChecksumMismatch { found: u16, computed: u16 },
    #[error("{0}")]
    Malformed(String),
}

/// Check and split one line (without its `\n`; a trailing `\r` is dropped). Never panics.
pub fn parse_device_line(raw: &[u8]) -> Result<DeviceLine, LineError> {
    let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
    if let Some((position, &byte)) = raw
        .iter()
        .enumerate()
        .find(|(_, b)| !(0x20..=0x7E).contains(*b))
    {
        return Err(LineError::NotAscii { byte, position });
    }
    // Printable ASCII only, so this is valid UTF-8 and every byte index is a char boundary.
    let text = std::str::from_utf8(raw).map_err(|e| LineError::Malformed(e.to_string()))?;
    let (body, tail) = text.rsplit_once('*').ok_or(LineError::NoChecksum)?;
    if tail.len() != 4 || !tail.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(LineError::BadChecksumFormat {
            found: tail.to_string(),
        });
    }
    let found = u16::from_str_radix(tail, 16).map_err(|_| LineError::BadChecksumFormat {
        found: tail.to_string(),
    })?;
    let computed = crc16(body.as_bytes());
    if found != computed {
        return Err(LineError::ChecksumMismatch { found, computed });
    }
    let mut words = body.split_ascii_whitespace();
    let first = words
        .next()
        .ok_or_else(|| LineError::Malformed("empty line".into()))?;
    if first == "!" {
        let what = words
            .next()
            .ok_or_else(|| LineError::Malformed("event without a name".into()))?;
        return Ok(DeviceLine::Event {
            what: what.to_string(),
            values: words.map(str::to_string).collect(),
        });
    }
    let seq = if first == "-" {
        None
    } else if !first.is_empty() && first.len() <= 5 && first.bytes().all(|b| b.is_ascii_digit()) {
        Some(first.parse::<u16>().map_err(|_| {
            LineError::Malformed(format!("sequence number `{first}` is above 65535"))
        })?)
    } else {
        return Err(LineError::Malformed(format!(
            "`{first}` is neither a sequence number, `-` nor `!`"
        )));
    };
    match words.next() {
        Some("OK") => {
            let verb = words
                .next()
                .ok_or_else(|| LineError::Malformed("OK without a verb".into()))?;
            Ok(DeviceLine::Ok {
                seq,
                verb: verb.to_string(),
                values: words.map(str::to_string).collect(),
            })
        }
        Some("ERR") => {
            let code = words
                .next()
                .ok_or_else(|| LineError::Malformed("ERR without a code".into()))?;
            Ok(DeviceLine::Refused {
                seq,
                code: code.to_string(),
                text: words.collect::<Vec<_>>().join(" "),
            })
        }
        Some(other) => Err(LineError::Malformed(format!(
            "expected OK or ERR after the sequence number, got `{other}`"
        ))),
        None => Err(LineError::Malformed(
            "nothing after the sequence number".into(),
        )),
    }
}

/// What the firmware says it is (the `OK ID` reply).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FirmwareIdentity {
    /// Must be [`FIRMWARE_NAME`].
    pub name: String,
    /// The firmware's own version, e.g. `1.0.0`.
    pub version: String,
    /// Protocol version; must be [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// The firmware refuses larger currents, per coil [A].
    pub limit_a: f64,
    /// Current per DAC step [A]; applied currents differ from requests by up to half of it.
    pub step_a: f64,
    /// The firmware's watchdog period [ms].
    pub watchdog_ms: u32,
}

impl FirmwareIdentity {
    /// Parse the `key=value` words of an `OK ID` reply; unknown keys are ignored.
    pub fn parse(values: &[String]) -> Result<FirmwareIdentity, String> {
        let get = |key: &str| -> Result<&str, String> {
            values
                .iter()
                .find_map(|w| w.strip_prefix(key).and_then(|r| r.strip_prefix('=')))
                .ok_or_else(|| format!("identity lacks `{key}=`"))
        };
        let number = |key: &str| -> Result<f64, String> {
            let text = get(key)?;
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                _ => Err(format!("identity `{key}={text}` is not a positive number")),
            }
        };
        let whole = |key: &str| -> Result<u32, String> {
            let text = get(key)?;
            text.parse::<u32>()
                .map_err(|_| format!("identity `{key}={text}` is not a whole number"))
        };
        Ok(FirmwareIdentity {
            name: get("name")?.to_string(),
            version: get("version")?.to_string(),
            protocol: whole("protocol")?,
            limit_a: number("limit_a")?,
            step_a: number("step_a")?,
            watchdog_ms: whole("watchdog_ms")?,
        })
    }
}

/// Counters of the link, for telemetry and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Commands answered with `OK`.
    pub exchanges: u64,
    /// `PING`s sent as heartbeats.
    pub heartbeats: u64,
    /// Replies to earlier commands, skipped.
    pub stale_lines: u64,
    /// Unreadable lines found waiting between commands, skipped.
    pub garbage_lines: u64,
    /// `! WDOG` events: the firmware zeroed the coils by itself.
    pub watchdog_trips: u64,
    /// `! BOOT` events after the handshake: the firmware restarted.
    pub restarts: u64,
}

/// The four coils behind the Arduino firmware on a serial port.
pub struct SerialCoils {
    port: Box<dyn SerialPort>,
    device: String,
    settings: SerialConfig,
    limit_a: f64,
    identity: FirmwareIdentity,
    next_seq: u16,
    /// Bytes read but not yet a whole line.
    inbox: Vec<u8>,
    /// What the firmware last reported applying [A].
    applied: Currents,
    /// What was last commanded and confirmed; `None` when unknown (after an error or event).
    commanded: Option<Currents>,
    last_exchange: Instant,
    /// A watchdog trip or restart reported by the firmware, returned by the next `apply`.
    pending_fault: Option<RigError>,
    /// The firmware restarted: set its watchdog period again before the next `SET`.
    needs_setup: bool,
    handshake_done: bool,
    stats: LinkStats,
}

impl std::fmt::Debug for SerialCoils {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialCoils")
            .field("device", &self.device)
            .field("identity", &self.identity)
            .field("limit_a", &self.limit_a)
            .field("applied", &self.applied)
            .finish_non_exhaustive()
    }
}

impl SerialCoils {
    /// Open `settings.port` at `settings.baud` and shake hands (see the module doc). `limit_a`
    /// is the configured `coils.max_current_a`.
    pub fn open(settings: &SerialConfig, limit_a: f64) -> Result<SerialCoils, RigError> {
        let device = settings.port.clone();
        if device.trim().is_empty() {
            return Err(RigError::Disconnected {
                device: "serial coils".into(),
                reason: "no serial port given (serial.port or --port)".into(),
            });
        }
        let port = serialport::new(&device, settings.baud)
            .timeout(Duration::from_millis(settings.reply_timeout_ms))
            .open()
            .map_err(|e| RigError::Disconnected {
                device: device.clone(),
                reason: format!("cannot open: {e}"),
            })?;
        SerialCoils::handshake(port, device, settings, limit_a)
    }

    /// [`SerialCoils::open`] with `config.serial` and `config.coils.max_current_a`.
    pub fn from_config(config: &Config) -> Result<SerialCoils, RigError> {
        SerialCoils::open(&config.serial, config.coils.max_current_a)
    }

    /// Shake hands over a port that is already open (tests use one end of a pseudo-terminal
    /// pair). `settings.port` is not used.
    pub fn with_port(
        port: Box<dyn SerialPort>,
        settings: &SerialConfig,
        limit_a: f64,
    ) -> Result<SerialCoils, RigError> {
        let device = port.name().unwrap_or_else(|| "serial port".to_string());
        SerialCoils::handshake(port, device, settings, limit_a)
    }

    fn handshake(
        port: Box<dyn SerialPort>,
        device: String,
        settings: &SerialConfig,
        limit_a: f64,
    ) -> Result<SerialCoils, RigError> {
        if !(limit_a.is_finite() && limit_a > 0.0) {
            return Err(RigError::CurrentLimit(CurrentLimitError {
                coil: CoilId::PlusX,
                current_a: limit_a,
                limit_a,
            }));
        }
        let mut coils = SerialCoils {
            port,
            device,
            settings: settings.clone(),
            limit_a,
            identity: FirmwareIdentity {
                name: String::new(),
                version: String::new(),
                protocol: 0,
                limit_a: 0.0,
                step_a: 0.0,
                watchdog_ms: 0,
            },
            next_seq: 1,
            inbox: Vec::new(),
            applied: Currents::ZERO,
            commanded: None,
            last_exchange: Instant::now(),
            pending_fault: None,
            needs_setup: false,
            handshake_done: false,
            stats: LinkStats::default(),
        };
        let identity = coils.identify_at_open()?;
        if identity.name != FIRMWARE_NAME {
            return Err(coils.protocol(format!(
                "the device is `{}`, not {FIRMWARE_NAME} (wrong firmware flashed?)",
                identity.name
            )));
        }
        if identity.protocol != PROTOCOL_VERSION {
            return Err(coils.protocol(format!(
                "the firmware speaks protocol {}, this program {PROTOCOL_VERSION}",
                identity.protocol
            )));
        }
        // The firmware is the last line of defence: it must not allow more than the config.
        if identity.limit_a > limit_a + 1e-9 {
            return Err(RigError::FirmwareLimit {
                device: coils.device.clone(),
                firmware_limit_a: identity.limit_a,
                configured_limit_a: limit_a,
            });
        }
        if identity.step_a >= identity.limit_a {
            return Err(coils.protocol(format!(
                "the firmware's DAC step {} A is not below its limit {} A",
                identity.step_a, identity.limit_a
            )));
        }
        coils.limit_a = limit_a.min(identity.limit_a);
        coils.identity = identity;
        coils.setup()?;
        coils.zero_once()?;
        coils.handshake_done = true;
        coils.pending_fault = None;
        Ok(coils)
    }

    /// Repeat `ID` until the firmware answers or `open_timeout_ms` passes. Anything else that
    /// arrives meanwhile (boot messages, replies to bytes cut off by a reset) is skipped.
    fn identify_at_open(&mut self) -> Result<FirmwareIdentity, RigError> {
        let open_deadline =
            Instant::now() + Duration::from_millis(self.settings.open_timeout_ms.max(1));
        let mut last_problem = String::from("no reply");
        loop {
            let now = Instant::now();
            if now >= open_deadline {
                return Err(RigError::Timeout {
                    device: format!(
                        "{} (no identity from the firmware; {last_problem}; is it flashed, powered, at {} baud?)",
                        self.device, self.settings.baud
                    ),
                    waited_ms: self.settings.open_timeout_ms,
                });
            }
            let reply_deadline = (now + self.reply_timeout()).min(open_deadline);
            let seq = self.take_seq();
            self.send(&Request::Identify, seq)?;
            loop {
                let raw = match self.read_line(reply_deadline) {
                    Ok(raw) => raw,
                    Err(RigError::Timeout { .. }) => break,
                    Err(e) => return Err(e),
                };
                match parse_device_line(&raw) {
                    Ok(DeviceLine::Ok {
                        seq: Some(s),
                        verb,
                        values,
                    }) if s == seq && verb == "ID" => {
                        self.last_exchange = Instant::now();
                        self.stats.exchanges += 1;
                        return FirmwareIdentity::parse(&values).map_err(|m| self.protocol(m));
                    }
                    Ok(DeviceLine::Ok { .. } | DeviceLine::Refused { .. }) => {
                        self.stats.stale_lines += 1;
                    }
                    Ok(DeviceLine::Event { .. }) => {}
                    Err(e) => {
                        self.stats.garbage_lines += 1;
                        last_problem = format!("unreadable line: {e}");
                    }
                }
            }
        }
    }

    /// Set the firmware's watchdog period and check the echo.
    fn setup(&mut self) -> Result<(), RigError> {
        let period_ms = self.settings.firmware_watchdog_ms;
        let values = self.exchange(&Request::SetWatchdog { period_ms })?;
        match values.as_slice() {
            [v] if v.parse::<u32>() == Ok(period_ms) => {
                self.identity.watchdog_ms = period_ms;
                self.needs_setup = false;
                Ok(())
            }
            _ => Err(self.protocol(format!(
                "asked for a watchdog of {period_ms} ms, the firmware answered `OK WDOG {}`",
                values.join(" ")
            ))),
        }
    }

    /// The firmware's identity (its watchdog period as set at open).
    pub fn identity(&self) -> &FirmwareIdentity {
        &self.identity
    }

    /// The limit this driver enforces: the smaller of the configured and the firmware's [A].
    pub fn limit_a(&self) -> f64 {
        self.limit_a
    }

    /// The currents the firmware last reported applying [A].
    pub fn applied(&self) -> Currents {
        self.applied
    }

    /// The port's name.
    pub fn device(&self) -> &str {
        &self.device
    }

    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Largest difference between a request and the firmware's echo [A]: half a DAC step plus
    /// the rounding of the request and of the echo to the wire's four decimals (and 1 uA for
    /// the float arithmetic of the firmware).
    pub fn echo_tolerance_a(&self) -> f64 {
        0.5 * self.identity.step_a + WIRE_QUANTUM_A + 1e-6
    }

    /// Ask the firmware what it applies now (`PING`; also feeds its watchdog).
    pub fn ping(&mut self) -> Result<Currents, RigError> {
        self.collect_waiting()?;
        let values = self.exchange(&Request::Ping)?;
        let now = self.parse_currents("PING", &values)?;
        self.applied = now;
        Ok(now)
    }

    /// Send a heartbeat if none went out for `serial.heartbeat_ms`, and check that the firmware
    /// still holds what was commanded. [`CoilDriver::apply`] does this by itself; call this only
    /// when the loop is alive but has nothing to apply.
    pub fn heartbeat(&mut self) -> Result<(), RigError> {
        self.collect_waiting()?;
        self.take_pending_fault()?;
        if self.last_exchange.elapsed() < Duration::from_millis(self.settings.heartbeat_ms) {
            return Ok(());
        }
        self.stats.heartbeats += 1;
        let now = self.ping()?;
        self.take_pending_fault()?;
        if let Some(commanded) = self.commanded {
            if !self.close(&now, &commanded) {
                self.commanded = None;
                return Err(self.protocol(format!(
                    "the firmware holds {:?} A but {:?} A was commanded",
                    now.0, commanded.0
                )));
            }
        }
        Ok(())
    }

    fn close(&self, a: &Currents, b: &Currents) -> bool {
        let tol = self.echo_tolerance_a();
        a.0.iter().zip(&b.0).all(|(x, y)| (x - y).abs() <= tol)
    }

    fn zero_once(&mut self) -> Result<(), RigError> {
        self.collect_waiting()?;
        self.exchange(&Request::Zero)?;
        self.applied = Currents::ZERO;
        self.commanded = Some(Currents::ZERO);
        Ok(())
    }

    fn take_pending_fault(&mut self) -> Result<(), RigError> {
        match self.pending_fault.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn take_seq(&mut self) -> u16 {
        let seq = self.next_seq;
        self.next_seq = if seq == u16::MAX { 1 } else { seq + 1 };
        seq
    }

    fn reply_timeout(&self) -> Duration {
        Duration::from_millis(self.settings.reply_timeout_ms.max(1))
    }

    fn protocol(&self, message: String) -> RigError {
        RigError::Protocol {
            device: self.device.clone(),
            message,
        }
    }

    fn disconnected(&self, reason: String) -> RigError {
        RigError::Disconnected {
            device: self.device.clone(),
            reason,
        }
    }

    fn send(&mut self, request: &Request, seq: u16) -> Result<(), RigError> {
        let line = frame_line(&request.body(seq));
        self.port
            .set_timeout(self.reply_timeout())
            .map_err(|e| self.disconnected(e.to_string()))?;
        match self.port.write_all(line.as_bytes()) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::TimedOut => Err(RigError::Timeout {
                device: format!("{} (writing {})", self.device, request.verb()),
                waited_ms: self.settings.reply_timeout_ms,
            }),
            Err(e) => Err(self.disconnected(format!("write failed: {e}"))),
        }
    }

    /// One command and its reply: the `OK` reply's values. Late replies to earlier commands
    /// are skipped; events are noted; a corrupted line or an `ERR` is a protocol error.
    fn exchange(&mut self, request: &Request) -> Result<Vec<String>, RigError> {
        let result = self.exchange_inner(request);
        if result.is_err() {
            // The firmware's state is not known after a failed command.
            self.commanded = None;
        }
        result
    }

    fn exchange_inner(&mut self, request: &Request) -> Result<Vec<String>, RigError> {
        let verb = request.verb();
        let seq = self.take_seq();
        self.send(request, seq)?;
        let deadline = Instant::now() + self.reply_timeout();
        loop {
            let raw = self.read_line(deadline).map_err(|e| match e {
                RigError::Timeout { device, waited_ms } => RigError::Timeout {
                    device: format!("{device} (no reply to {verb})"),
                    waited_ms,
                },
                other => other,
            })?;
            let line = parse_device_line(&raw).map_err(|e| {
                self.protocol(format!(
                    "corrupted reply to {verb}: {e}: `{}`",
                    String::from_utf8_lossy(&raw).escape_debug()
                ))
            })?;
            match line {
                DeviceLine::Event { what, values } => self.note_event(&what, &values),
                DeviceLine::Ok { seq: s, .. } if s != Some(seq) => self.stats.stale_lines += 1,
                DeviceLine::Refused { seq: s, .. } if s.is_some() && s != Some(seq) => {
                    self.stats.stale_lines += 1
                }
                DeviceLine::Refused { code, text, .. } => {
                    return Err(
                        self.protocol(format!("the firmware refused {verb}: ERR {code} {text}"))
                    )
                }
                DeviceLine::Ok {
                    verb: got, values, ..
                } => {
                    if got != verb {
                        return Err(self.protocol(format!("reply to {verb} is `OK {got}`")));
                    }
                    self.last_exchange = Instant::now();
                    self.stats.exchanges += 1;
                    return Ok(values);
                }
            }
        }
    }

    fn note_event(&mut self, what: &str, values: &[String]) {
        match what {
            "WDOG" => {
                let watchdog_ms = values
                    .first()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(u64::from(self.identity.watchdog_ms));
                tracing::warn!(
                    device = %self.device,
                    watchdog_ms,
                    "the coil firmware's watchdog zeroed the coils"
                );
                self.stats.watchdog_trips += 1;
                self.applied = Currents::ZERO;
                self.commanded = None;
                self.pending_fault = Some(RigError::WatchdogTripped {
                    device: self.device.clone(),
                    watchdog_ms,
                });
            }
            "BOOT" => {
                self.applied = Currents::ZERO;
                self.commanded = None;
                if self.handshake_done {
                    tracing::warn!(device = %self.device, "the coil firmware restarted");
                    self.stats.restarts += 1;
                    self.needs_setup = true;
                    self.pending_fault = Some(RigError::FirmwareRestarted {
                        device: self.device.clone(),
                    });
                }
            }
            other => tracing::debug!(device = %self.device, event = other, "firmware event"),
        }
    }

    /// Read what is already waiting without blocking: events are noted, late replies and
    /// garbage are dropped, and an unfinished line (the rest of a reply that timed out) is
    /// discarded, so the next command starts clean.
    fn collect_waiting(&mut self) -> Result<(), RigError> {
        let mut buf = [0u8; 256];
        // Bounded, so a device that never stops talking cannot hold the loop.
        for _ in 0..64 {
            self.port
                .set_timeout(Duration::ZERO)
                .map_err(|e| self.disconnected(e.to_string()))?;
            match self.port.read(&mut buf) {
                Ok(0) => return Err(self.disconnected("end of stream".into())),
                Ok(n) => self.inbox.extend_from_slice(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) =>
                {
                    break
                }
                Err(e) => return Err(self.disconnected(format!("read failed: {e}"))),
            }
        }
        while let Some(pos) = self.inbox.iter().position(|&b| b == b'\n') {
            let raw: Vec<u8> = self.inbox.drain(..=pos).collect();
            let raw = &raw[..raw.len() - 1];
            if raw.is_empty() || raw == b"\r" {
                continue;
            }
            match parse_device_line(raw) {
                Ok(DeviceLine::Event { what, values }) => self.note_event(&what, &values),
                Ok(_) => self.stats.stale_lines += 1,
                Err(e) => {
                    self.stats.garbage_lines += 1;
                    tracing::warn!(device = %self.device, error = %e, "unreadable line from the coil firmware skipped");
                }
            }
        }
        self.inbox.clear();
        Ok(())
    }

    /// The next whole line (without `\n`), waiting until `deadline` at most.
    fn read_line(&mut self, deadline: Instant) -> Result<Vec<u8>, RigError> {
        let mut buf = [0u8; 256];
        loop {
            if let Some(pos) = self.inbox.iter().position(|&b| b == b'\n') {
                let raw: Vec<u8> = self.inbox.drain(..=pos).collect();
                let raw = &raw[..raw.len() - 1];
                if raw.is_empty() || raw == b"\r" {
                    continue;
                }
                return Ok(raw.to_vec());
            }
            if self.inbox.len() > MAX_LINE_BYTES {
                let n = self.inbox.len();
                self.inbox.clear();
                return Err(self.protocol(format!(
                    "{n} bytes without a line end (garbage on the line, or the wrong baud rate?)"
                )));
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RigError::Timeout {
                    device: self.device.clone(),
                    waited_ms: self.settings.reply_timeout_ms,
                });
            }
            self.port
                .set_timeout(deadline - now)
                .map_err(|e| self.disconnected(e.to_string()))?;
            match self.port.read(&mut buf) {
                Ok(0) => return Err(self.disconnected("end of stream".into())),
                Ok(n) => self.inbox.extend_from_slice(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(self.disconnected(format!("read failed: {e}"))),
            }
        }
    }

    fn parse_currents(&self, verb: &str, values: &[String]) -> Result<Currents, RigError> {
        let parsed: Vec<f64> = values
            .iter()
            .filter_map(|v| v.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect();
        match parsed.as_slice() {
            [a, b, c, d] if values.len() == 4 => Ok(Currents([*a, *b, *c, *d])),
            _ => Err(self.protocol(format!(
                "`OK {verb} {}` does not carry four currents",
                values.join(" ")
            ))),
        }
    }
}

impl CoilDriver for SerialCoils {
    fn apply(&mut self, currents: &Currents) -> Result<(), RigError> {
        check_currents(currents, self.limit_a)?;
        self.collect_waiting()?;
        self.take_pending_fault()?;
        if self.needs_setup {
            self.setup()?;
        }
        if self.commanded == Some(*currents) {
            return self.heartbeat();
        }
        let values = self.exchange(&Request::Set(*currents))?;
        let echoed = self.parse_currents("SET", &values)?;
        self.applied = echoed;
        if !self.close(&echoed, currents) {
            self.commanded = None;
            return Err(self.protocol(format!(
                "asked for {:?} A, the firmware applied {:?} A",
                currents.0, echoed.0
            )));
        }
        self.commanded = Some(*currents);
        Ok(())
    }

    fn safe_off(&mut self) -> Result<(), RigError> {
        let attempts = self.settings.safe_off_attempts.max(1);
        let mut last_error = None;
        for attempt in 1..=attempts {
            match self.zero_once() {
                Ok(()) => {
                    if let Some(fault) = self.pending_fault.take() {
                        // The coils are off now, which is what the event meant too.
                        tracing::warn!(device = %self.device, %fault, "cleared by safe_off");
                    }
                    return Ok(());
                }
                Err(e) => {
                    tracing::warn!(device = %self.device, attempt, attempts, error = %e, "ZERO failed");
                    last_error = Some(e);
                }
            }
        }
        Err(last_error.unwrap_or_else(|| self.protocol("ZERO was never sent".into())))
    }
}

impl Drop for SerialCoils {
    /// Zero the coils if they may be on; the firmware's watchdog is the backstop if this fails.
    fn drop(&mut self) {
        if self.commanded != Some(Currents::ZERO) {
            let _ = self.zero_once();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc16_matches_the_ccitt_false_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
        assert_eq!(crc16(b""), 0xFFFF);
    }

    #[test]
    fn commands_are_framed_with_sequence_and_checksum() {
        let body = Request::Set(Currents([0.1, 0.0, 0.25, -0.05])).body(17);
        assert_eq!(body, "17 SET 0.1000 0.0000 0.2500 -0.0500");
        let line = frame_line(&body);
        assert!(line.ends_with('\n'));
        let crc = format!("{:04X}", crc16(body.as_bytes()));
        assert_eq!(line, format!("{body}*{crc}\n"));
        assert_eq!(Request::Zero.body(3), "3 ZERO");
        assert_eq!(
            Request::SetWatchdog { period_ms: 1000 }.body(4),
            "4 WDOG 1000"
        );
        // Tiny values never turn into exponents.
        assert_eq!(format_current(1e-12), "0.0000");
    }

    fn framed(body: &str) -> Vec<u8> {
        format!("{body}*{:04X}\r", crc16(body.as_bytes())).into_bytes()
    }

    #[test]
    fn device_lines_parse() {
        assert_eq!(
            parse_device_line(&framed("7 OK SET 0.1000 0 0 0")),
            Ok(DeviceLine::Ok {
                seq: Some(7),
                verb: "SET".into(),
                values: vec!["0.1000".into(), "0".into(), "0".into(), "0".into()],
            })
        );
        assert_eq!(
            parse_device_line(&framed("- ERR CRC expected 1234")),
            Ok(DeviceLine::Refused {
                seq: None,
                code: "CRC".into(),
                text: "expected 1234".into(),
            })
        );
        assert_eq!(
            parse_device_line(&framed("! WDOG 1000")),
            Ok(DeviceLine::Event {
                what: "WDOG".into(),
                values: vec!["1000".into()],
            })
        );
    }

    #[test]
    fn bad_lines_are_refused() {
        assert_eq!(
            parse_device_line(b"7 OK PING 0 0 0 0"),
            Err(LineError::NoChecksum)
        );
        let mut line = framed("7 OK PING 0 0 0 0");
        line[2] = b'X';
        assert!(matches!(
            parse_device_line(&line),
            Err(LineError::ChecksumMismatch { .. })
        ));
        assert!(matches!(
            parse_device_line(b"7 OK\xff*0000"),
            Err(LineError::NotAscii { byte: 0xFF, .. })
        ));
        assert!(matches!(
            parse_device_line(b"7 OK*12G4"),
            Err(LineError::BadChecksumFormat { .. })
        ));
        for body in [
            "99999 OK ID",
            "x OK ID",
            "7 MAYBE",
            "7",
            "!",
            "7 OK",
            "7 ERR",
            "",
        ] {
            assert!(
                matches!(
                    parse_device_line(&framed(body)),
                    Err(LineError::Malformed(_))
                ),
                "{body}"
            );
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // A small deterministic generator: bytes biased towards the protocol's alphabet.
        let alphabet = b"0123456789ABCDEF OKERRSETPINGIDZEROWDOG!*-.=\r\n\xff\x00";
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..20_000 {
            let mut line = Vec::new();
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let len = (state % 40) as usize;
            for _ in 0..len {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                line.push(alphabet[(state % alphabet.len() as u64) as usize]);
            }
            let _ = parse_device_line(&line);
            if let Ok(DeviceLine::Ok { values, .. }) = parse_device_line(&line) {
                let _ = FirmwareIdentity::parse(&values);
            }
        }
    }

    #[test]
    fn identity_parses_and_names_what_is_missing() {
        let words = |s: &str| s.split(' ').map(str::to_string).collect::<Vec<_>>();
        let id = FirmwareIdentity::parse(&words(
            "name=microsteer-coils version=1.0.0 protocol=1 limit_a=0.8000 step_a=0.000488 watchdog_ms=1000 extra=1",
        ))
        .unwrap();
        assert_eq!(id.name, FIRMWARE_NAME);
        assert_eq!(id.protocol, 1);
        assert!((id.limit_a - 0.8).abs() < 1e-12);
        assert_eq!(id.watchdog_ms, 1000);
        let err =
            FirmwareIdentity::parse(&words("name=x version=1 protocol=1 limit_a=0.8")).unwrap_err();
        assert!(err.contains("step_a"), "{err}");
        let err = FirmwareIdentity::parse(&words(
            "name=x version=1 protocol=1 limit_a=nan step_a=0.1 watchdog_ms=1",
        ))
        .unwrap_err();
        assert!(err.contains("limit_a"), "{err}");
    }
}
