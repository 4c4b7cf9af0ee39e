// microsteer_coils.ino: coil current firmware for microsteer (protocol version 1).
//
// An Arduino Uno or Nano (ATmega328P, 5 V, 16 MHz) takes four coil currents over USB serial and
// turns them into the analog command voltages of four current amplifiers (the thesis used Elmo
// 'Whistle' servo controllers as current sources), through one MCP4728 quad 12-bit I2C DAC.
// It zeroes the coils by itself when no valid command arrives for the watchdog period.
//
// The protocol, the wiring and the scaling are described in ../README.md; the host side is
// server/rig/serial_coils.rs. Keep all three consistent.
//
// Safety layers here: commands beyond CURRENT_LIMIT_A are refused (never clipped); the
// command watchdog zeroes the coils and disables the amplifiers; the amplifiers are disabled
// whenever all currents are zero, while the board boots, and on a DAC fault (ENABLE_PIN with a
// pull-down); the AVR hardware watchdog resets a hung sketch, which disables the amplifiers.

#include <Wire.h>
#include <avr/wdt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

// ---------------------------------------------------------------------------------------------
// Configuration: check every line against your rig before flashing.

#define FIRMWARE_NAME "microsteer-coils"
#define FIRMWARE_VERSION "1.0.0"
#define PROTOCOL_VERSION 1
#define BAUD 115200                 // serial.baud in the host config must match

// Amplifier scaling: output current per volt of differential command input [A/V]. Set the
// amplifier's analog-command scaling (in its setup software) to this value.
#define AMPS_PER_VOLT 0.4
// Commands with a larger magnitude are refused [A]. Must not be above coils.max_current_a in
// the host config (the host refuses to run otherwise). Use at most four decimals.
#define CURRENT_LIMIT_A 0.8

#define DAC_VREF_V 5.0              // MCP4728 referenced to VDD = the Arduino's 5 V [V]
#define DAC_CODES 4096              // 12 bits
#define DAC_ZERO_CODE 2048          // code that equals the 2.5 V mid reference: zero current
#define MCP4728_ADDRESS 0x60        // factory default (A2 A1 A0 = 000)

#define ENABLE_PIN 8                // to the amplifiers' enable inputs; -1 when not wired
#define ENABLE_ACTIVE HIGH          // level that enables them (use a pull resistor to the other)
#define LED_PIN LED_BUILTIN         // lit while any coil is on

#define DEFAULT_WATCHDOG_MS 1000UL  // command watchdog after every reset [ms]
#define MIN_WATCHDOG_MS 20UL
#define MAX_WATCHDOG_MS 60000UL
#define USE_AVR_WATCHDOG 1          // 0 on an old Nano bootloader that loops after a watchdog reset

#define MAX_LINE 63                 // longest accepted command line, without the line end

// Coil order everywhere: +x, -x, +y, -y, on DAC channels A, B, C, D.
const char *const COIL_NAME[4] = {"+x", "-x", "+y", "-y"};
// +1, or -1 for a coil whose amplifier output is wired the other way round.
const int8_t COIL_SIGN[4] = {1, 1, 1, 1};
// Zero trim per channel [DAC codes]: adjust until each amplifier delivers 0 A at ZERO.
const int16_t ZERO_TRIM[4] = {0, 0, 0, 0};

// Current per DAC code [A]: 5 V / 4096 * 0.4 A/V = 0.000488 A.
constexpr float AMPS_PER_CODE = (DAC_VREF_V / DAC_CODES) * AMPS_PER_VOLT;
// The limit must fit in the DAC's range on either side of zero, with room for the trim.
static_assert(CURRENT_LIMIT_A / AMPS_PER_CODE < DAC_ZERO_CODE - 64,
              "CURRENT_LIMIT_A is beyond the DAC range: lower it or raise AMPS_PER_VOLT");

// ---------------------------------------------------------------------------------------------
// State.

float applied[4] = {0, 0, 0, 0};    // what is applied now [A]
bool coilsOn = false;               // any applied current is not zero
unsigned long watchdogMs = DEFAULT_WATCHDOG_MS;
unsigned long lastValidMs = 0;      // millis() of the last valid command
uint8_t resetCause = 0;             // MCUSR at boot

char line[MAX_LINE + 1];
uint8_t lineLen = 0;
bool lineTooLong = false;
// The first byte of this line that is not printable ASCII, or -1. Such a line is refused as a
// whole: a NUL in it would end the C string early and hide the "*crc" behind it.
int lineBadByte = -1;

// ---------------------------------------------------------------------------------------------
// CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF): "123456789" gives 29B1.

uint16_t crcUpdate(uint16_t crc, uint8_t b) {
  crc ^= (uint16_t)b << 8;
  for (uint8_t i = 0; i < 8; i++) {
    crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

uint16_t crcOf(const char *s) {
  uint16_t crc = 0xFFFF;
  while (*s) crc = crcUpdate(crc, (uint8_t)*s++);
  return crc;
}

// ---------------------------------------------------------------------------------------------
// Output: every line goes through out(), which keeps the running CRC; endLine() appends it.

uint16_t outCrc;

void beginLine(const char *seq) {
  outCrc = 0xFFFF;
  const char *p = seq;
  while (*p) { outCrc = crcUpdate(outCrc, (uint8_t)*p); Serial.write(*p++); }
}

void out(const char *s) {
  while (*s) { outCrc = crcUpdate(outCrc, (uint8_t)*s); Serial.write(*s++); }
}

// Floats this sketch prints: currents parsed from at most 12 characters (so |v| < 1e12) and
// constants, with at most 8 decimals. dtostrf writes every digit before the point, so the
// buffer holds sign, 12 digits, point, 8 decimals and the NUL; anything larger or not finite
// is printed as a word instead of overrunning it.
#define OUT_FLOAT_MAX 1e12
#define OUT_FLOAT_DECIMALS 8

void outFloat(float v, uint8_t decimals) {
  char buf[1 + 12 + 1 + OUT_FLOAT_DECIMALS + 1];
  if (v == 0) v = 0;                // no "-0.0000"
  if (!(fabs(v) < OUT_FLOAT_MAX)) { out(v > 0 ? "huge" : "-huge"); return; }
  if (decimals > OUT_FLOAT_DECIMALS) decimals = OUT_FLOAT_DECIMALS;
  dtostrf(v, 1, decimals, buf);
  out(buf);
}

void outUnsigned(unsigned long v) {
  char buf[11];
  ultoa(v, buf, 10);
  out(buf);
}

void endLine() {
  char buf[8];
  snprintf(buf, sizeof buf, "*%04X\r\n", outCrc);
  Serial.print(buf);
}

void replyError(const char *seq, const char *code, const char *detail) {
  beginLine(seq);
  out(" ERR ");
  out(code);
  if (detail && *detail) { out(" "); out(detail); }
  endLine();
}

void outApplied() {
  for (uint8_t i = 0; i < 4; i++) { out(" "); outFloat(applied[i], 4); }
}

// ---------------------------------------------------------------------------------------------
// The DAC and the amplifiers.

void setAmplifiers(bool on) {
#if ENABLE_PIN >= 0
  digitalWrite(ENABLE_PIN, on ? ENABLE_ACTIVE : !ENABLE_ACTIVE);
#endif
  digitalWrite(LED_PIN, on ? HIGH : LOW);
}

// MCP4728 "fast write": two bytes per channel A..D, 0 0 PD1 PD0 D11..D8 then D7..D0
// (PD = 00: normal operation). With LDAC tied low the outputs follow at once.
bool dacWrite(const int16_t codes[4]) {
  Wire.beginTransmission(MCP4728_ADDRESS);
  for (uint8_t i = 0; i < 4; i++) {
    uint16_t v = (uint16_t)constrain(codes[i], 0, DAC_CODES - 1);
    Wire.write((uint8_t)((v >> 8) & 0x0F));
    Wire.write((uint8_t)(v & 0xFF));
  }
  return Wire.endTransmission() == 0;
}

bool dacSetup() {
  Wire.beginTransmission(MCP4728_ADDRESS);
  Wire.write(0x80);                 // "write VREF": 1 0 0 x A B C D = 0 -> all channels VDD
  if (Wire.endTransmission() != 0) return false;
  Wire.beginTransmission(MCP4728_ADDRESS);
  Wire.write(0xC0);                 // "write gain": 1 1 0 x A B C D = 0 -> all x1
  return Wire.endTransmission() == 0;
}

// DAC steps from zero for a current [A] (rounded to the nearest step).
long stepsFor(float amps) {
  return lround(amps / AMPS_PER_CODE);
}

// Apply four currents that are already checked against the limit. False on a DAC fault, after
// which the amplifiers are disabled and nothing is applied.
bool applyCurrents(const float amps[4]) {
  int16_t codes[4];
  float now[4];
  bool any = false;
  for (uint8_t i = 0; i < 4; i++) {
    long steps = stepsFor(amps[i]);
    codes[i] = (int16_t)(DAC_ZERO_CODE + ZERO_TRIM[i] + COIL_SIGN[i] * steps);
    now[i] = steps * AMPS_PER_CODE;
    if (steps != 0) any = true;
  }
  if (!any) setAmplifiers(false);   // zero: disable first, then set the outputs
  if (!dacWrite(codes)) {
    setAmplifiers(false);
    for (uint8_t i = 0; i < 4; i++) applied[i] = 0;
    coilsOn = false;
    return false;
  }
  for (uint8_t i = 0; i < 4; i++) applied[i] = now[i];
  coilsOn = any;
  if (any) setAmplifiers(true);
  return true;
}

bool zeroCoils() {
  const float zero[4] = {0, 0, 0, 0};
  return applyCurrents(zero);
}

// ---------------------------------------------------------------------------------------------
// Parsing.

bool isDigits(const char *s) {
  if (!*s) return false;
  for (; *s; s++) if (*s < '0' || *s > '9') return false;
  return true;
}

// A current in amps: [+-]digits[.digits], nothing else (no exponent, no "nan").
bool parseAmps(const char *t, float *value) {
  const char *p = t;
  uint8_t digits = 0;
  bool dot = false;
  if (*p == '+' || *p == '-') p++;
  for (; *p; p++) {
    if (*p >= '0' && *p <= '9') digits++;
    else if (*p == '.' && !dot) dot = true;
    else return false;
  }
  if (digits == 0 || strlen(t) > 12) return false;
  *value = (float)atof(t);
  return true;
}

// The sequence number at the start of a line, best effort (for error replies): "-" if none.
void leadingSeq(const char *s, char seq[6]) {
  uint8_t n = 0;
  while (s[n] >= '0' && s[n] <= '9' && n < 5) n++;
  if (n > 0 && (s[n] == ' ' || s[n] == '*' || s[n] == 0)) {
    memcpy(seq, s, n);
    seq[n] = 0;
  } else {
    strcpy(seq, "-");
  }
}

int hexDigit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}

// ---------------------------------------------------------------------------------------------
// One command line (without its line end).

void handleLine(char *s) {
  char seq[6];
  leadingSeq(s, seq);

  // Optional checksum: "*XXXX" at the end, over every byte before the '*'.
  char *star = strrchr(s, '*');
  if (star) {
    const char *hex = star + 1;
    uint16_t given = 0;
    bool ok = strlen(hex) == 4;
    for (uint8_t i = 0; ok && i < 4; i++) {
      int d = hexDigit(hex[i]);
      if (d < 0) ok = false; else given = (uint16_t)((given << 4) | d);
    }
    *star = 0;
    if (!ok || given != crcOf(s)) { replyError(seq, "CRC", ""); return; }
  }

  // Split into words.
  char *words[8];
  uint8_t n = 0;
  for (char *w = strtok(s, " "); w && n < 8; w = strtok(NULL, " ")) words[n++] = w;
  if (n == 0) return;               // an empty line: ignored
  uint8_t first = 0;
  if (isDigits(words[0])) {
    if (strlen(words[0]) > 5 || atol(words[0]) > 65535L) { replyError("-", "PARSE", "sequence number"); return; }
    first = 1;
  }
  if (first >= n) { replyError(seq, "PARSE", "no command"); return; }
  char *verb = words[first];
  for (char *p = verb; *p; p++) if (*p >= 'a' && *p <= 'z') *p -= 'a' - 'A';
  char **args = words + first + 1;
  uint8_t nargs = n - first - 1;

  if (strcmp(verb, "ID") == 0 && nargs == 0) {
    lastValidMs = millis();
    beginLine(seq);
    out(" OK ID name=" FIRMWARE_NAME " version=" FIRMWARE_VERSION " protocol=");
    outUnsigned(PROTOCOL_VERSION);
    out(" limit_a="); outFloat(CURRENT_LIMIT_A, 4);
    out(" step_a="); outFloat(AMPS_PER_CODE, 8);
    out(" watchdog_ms="); outUnsigned(watchdogMs);
    endLine();
  } else if (strcmp(verb, "PING") == 0 && nargs == 0) {
    lastValidMs = millis();
    beginLine(seq); out(" OK PING"); outApplied(); endLine();
  } else if (strcmp(verb, "ZERO") == 0 && nargs == 0) {
    lastValidMs = millis();
    bool dacOk = zeroCoils();
#if ENABLE_PIN >= 0
    dacOk = true;                   // the amplifiers are disabled: the coils are off regardless
#endif
    if (dacOk) { beginLine(seq); out(" OK ZERO"); endLine(); }
    else replyError(seq, "DAC", "no answer from the DAC");
  } else if (strcmp(verb, "SET") == 0) {
    if (nargs != 4) { replyError(seq, "PARSE", "SET needs 4 currents"); return; }
    float amps[4];
    for (uint8_t i = 0; i < 4; i++) {
      if (!parseAmps(args[i], &amps[i])) { replyError(seq, "PARSE", args[i]); return; }
    }
    for (uint8_t i = 0; i < 4; i++) {
      if (fabs(amps[i]) > CURRENT_LIMIT_A) {
        // Refused: nothing changes (and the watchdog is not fed).
        beginLine(seq); out(" ERR LIMIT "); out(COIL_NAME[i]); out(" ");
        outFloat(amps[i], 4); out(" limit "); outFloat(CURRENT_LIMIT_A, 4); endLine();
        return;
      }
    }
    lastValidMs = millis();
    if (!applyCurrents(amps)) { replyError(seq, "DAC", "no answer from the DAC"); return; }
    beginLine(seq); out(" OK SET"); outApplied(); endLine();
  } else if (strcmp(verb, "WDOG") == 0 && nargs == 1) {
    unsigned long ms = isDigits(args[0]) && strlen(args[0]) <= 6 ? strtoul(args[0], NULL, 10) : 0;
    if (ms < MIN_WATCHDOG_MS || ms > MAX_WATCHDOG_MS) { replyError(seq, "RANGE", args[0]); return; }
    lastValidMs = millis();
    watchdogMs = ms;
    beginLine(seq); out(" OK WDOG"); out(" "); outUnsigned(watchdogMs); endLine();
  } else if (strcmp(verb, "ID") == 0 || strcmp(verb, "PING") == 0 || strcmp(verb, "ZERO") == 0 ||
             strcmp(verb, "WDOG") == 0) {
    replyError(seq, "PARSE", "wrong number of arguments");
  } else {
    replyError(seq, "UNKNOWN", verb);
  }
}

// ---------------------------------------------------------------------------------------------

void setup() {
  resetCause = MCUSR;
  MCUSR = 0;
  wdt_disable();

#if ENABLE_PIN >= 0
  digitalWrite(ENABLE_PIN, !ENABLE_ACTIVE);   // amplifiers stay disabled until a SET
  pinMode(ENABLE_PIN, OUTPUT);
#endif
  pinMode(LED_PIN, OUTPUT);
  setAmplifiers(false);

  Wire.begin();
  Wire.setClock(400000);
  // A stuck I2C bus must not hang the sketch [us]. Not behind WIRE_HAS_TIMEOUT: Debian's AVR
  // core 1.8.7 has setWireTimeout but not that macro, which silently left the timeout off.
  Wire.setWireTimeout(3000, true);
  bool dacOk = dacSetup() && zeroCoils();

  Serial.begin(BAUD);
  beginLine("!");
  out(" BOOT name=" FIRMWARE_NAME " version=" FIRMWARE_VERSION " reset=");
  if (resetCause & _BV(WDRF)) out("watchdog");
  else if (resetCause & _BV(BORF)) out("brownout");
  else if (resetCause & _BV(EXTRF)) out("external");
  else out("power");
  if (!dacOk) out(" dac=missing");
  endLine();

  lastValidMs = millis();
#if USE_AVR_WATCHDOG
  wdt_enable(WDTO_500MS);
#endif
}

void loop() {
  wdt_reset();

  while (Serial.available() > 0) {
    int c = Serial.read();
    if (c == '\n') {
      line[lineLen] = 0;
      if (lineTooLong) {
        char seq[6];
        leadingSeq(line, seq);
        replyError(seq, "LONG", "");
      } else if (lineBadByte >= 0) {
        char seq[6];
        char detail[10];
        leadingSeq(line, seq);
        snprintf(detail, sizeof detail, "byte 0x%02X", lineBadByte);
        replyError(seq, "PARSE", detail);
      } else {
        handleLine(line);
      }
      lineLen = 0;
      lineTooLong = false;
      lineBadByte = -1;
    } else if (c == '\r') {
      // ignored: serial monitors may send CR LF
    } else if (lineLen < MAX_LINE) {
      if ((c < ' ' || c > '~') && lineBadByte < 0) lineBadByte = c;
      line[lineLen++] = (char)c;
    } else {
      lineTooLong = true;
    }
  }

  // The command watchdog: coils on and no valid command for watchdogMs -> zero and report.
  if (coilsOn && (unsigned long)(millis() - lastValidMs) > watchdogMs) {
    zeroCoils();                    // also disables the amplifiers, even if the DAC fails
    beginLine("!");
    out(" WDOG ");
    outUnsigned(watchdogMs);
    endLine();
  }
}
