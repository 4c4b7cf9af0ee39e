// microsteer-hil: the coil firmware's ELF on a simulated Arduino Uno (simavr), for the HIL tests.
//
// The ATmega328P runs at 16 MHz in simavr. Its UART0 is bridged to a pseudo-terminal, whose
// slave path is printed on stdout as `pty PATH` (and linked at --link PATH), so the real host
// driver (SerialCoils, `microsteer coils --port PATH`) opens it like the Uno's /dev/ttyACM0.
// An MCP4728 quad DAC is modelled on the I2C bus at address 0x60, for the commands the sketch
// sends (fast write, write VREF, write gain; anything else is logged as `dac_error`), and the
// amplifiers' enable line D8 (PB0) with its pull-down is watched. Everything is written to the
// log (--log PATH) with the simulated time in nanoseconds since power-on:
//
//   t_ns dac CH CODE PD    a channel (A..D) written: 12-bit code, power-down bits (0 = on)
//   t_ns dac_vref BITS     write VREF (bits A B C D; 0 = VDD)
//   t_ns dac_gain BITS     write gain (bits A B C D; 0 = x1)
//   t_ns dac_error TEXT    a transfer this model does not expect
//   t_ns enable 0|1        the enable line: driven high only when D8 is an output at 1
//   t_ns led 0|1           D13
//   t_ns rx_sol / rx_eol   the first byte of a host line was put on the wire / its '\n' was read
//   t_ns tx T_END TEXT     the firmware wrote a line's '\n' to UDR0 (its stop bit ends at T_END);
//                          TEXT is the line without "\r\n", other bytes outside ' '..'~' as \xNN
//   t_ns crash STATE       the simulated CPU stopped (the harness then exits with status 3)
//
// Timing is simavr's: a UART frame is 11 bit times (it counts a parity slot even without
// parity), and an I2C byte 9 us whatever the bus clock (22.5 us at the sketch's 400 kHz).
//
// The DAC starts with the MCP4728's factory EEPROM content: every channel code 0, VREF = VDD,
// gain x1, powered on; the enable line starts released (pulled to "disabled").
//
// --speed realtime (default) keeps simulated time from running ahead of the wall clock, as a
// real board; --speed max runs as fast as this machine can (the firmware then sees more
// simulated time per wall second, which is what the protocol and benchmark tests want).
// --no-dac leaves the bus empty (every address NACKed). The process ends when its parent does.
//
// Written against simavr's C API (avr_make_mcu_by_name, avr_init, avr_load_firmware, avr_run;
// the UART and TWI through their IRQs), after its examples' way of wiring parts.

#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_ioport.h>
#include <avr_twi.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>
#include <sim_time.h>

#define MCP4728_ADDRESS 0x60
#define FREQUENCY 16000000u
// ATmega328P data addresses (datasheet, register summary).
#define DDRB_ADDR 0x24
#define PORTB_ADDR 0x25
#define UCSR0A_ADDR 0xC0
#define UBRR0L_ADDR 0xC4
#define UBRR0H_ADDR 0xC5

static avr_t *avr;
static FILE *logf;
static int master = -1;

static uint64_t now_ns(void) { return avr_cycles_to_nsec(avr, avr->cycle); }

// ---- the log --------------------------------------------------------------------------------

static int log_dirty;

static void logline(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void logline(const char *fmt, ...) {
    va_list ap;
    fprintf(logf, "%llu ", (unsigned long long)now_ns());
    va_start(ap, fmt);
    vfprintf(logf, fmt, ap);
    va_end(ap);
    fputc('\n', logf);
    log_dirty = 1;
}

// ---- the UART bridge ------------------------------------------------------------------------

// Host -> AVR: bytes read from the pty wait here and go on the wire one at a time, each when
// the UART has taken the one before (simavr then delivers it one frame time later).
#define IN_CAP 4096
static uint8_t in_buf[IN_CAP];
static size_t in_head, in_len;
static int uart_ready;      // the UART's input FIFO is empty (XON seen since the last byte)
static int rx_line_start = 1;
static int rx_eol_in_flight;
static avr_irq_t *uart_in;

// AVR -> host: bytes waiting for the pty.
#define OUT_CAP (1 << 20)
static uint8_t out_buf[OUT_CAP];
static size_t out_len;
static unsigned long long out_dropped;

// One UART frame [ns], from the baud registers as simavr times it (start, 8 data, a parity
// slot it always counts, 1 stop).
static uint64_t frame_ns(void) {
    unsigned ubrr = avr->data[UBRR0L_ADDR] | ((unsigned)avr->data[UBRR0H_ADDR] << 8);
    unsigned cycles_per_bit = (ubrr + 1) * ((avr->data[UCSR0A_ADDR] & 0x02) ? 8 : 16);
    return avr_cycles_to_nsec(avr, (avr_cycle_count_t)cycles_per_bit * 11);
}

static void feed_one(void) {
    if (!uart_ready || in_len == 0)
        return;
    uint8_t b = in_buf[in_head];
    in_head = (in_head + 1) % IN_CAP;
    in_len--;
    if (rx_line_start)
        logline("rx_sol");
    rx_line_start = b == '\n';
    rx_eol_in_flight = b == '\n';
    uart_ready = 0;
    avr_raise_irq(uart_in, b);
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value; (void)param;
    if (!uart_ready && rx_eol_in_flight) {
        logline("rx_eol");
        rx_eol_in_flight = 0;
    }
    uart_ready = 1;
    feed_one();
}

static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    if (value)
        uart_ready = 0;
}

static char tx_text[4 * 256 + 1];
static size_t tx_text_len;

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    if (out_len < OUT_CAP)
        out_buf[out_len++] = b;
    else
        out_dropped++;
    if (b == '\n') {
        if (tx_text_len >= 4 && !memcmp(tx_text + tx_text_len - 4, "\\x0D", 4))
            tx_text_len -= 4;   // the "\r" of "\r\n"
        tx_text[tx_text_len] = 0;
        logline("tx %llu %s", (unsigned long long)(now_ns() + frame_ns()), tx_text);
        tx_text_len = 0;
    } else if (tx_text_len + 4 < sizeof tx_text) {
        if (b >= ' ' && b <= '~') {
            tx_text[tx_text_len++] = (char)b;
        } else {
            tx_text_len += (size_t)snprintf(tx_text + tx_text_len, 5, "\\x%02X", b);
        }
    }
}

// ---- the MCP4728 ----------------------------------------------------------------------------

static int dac_present = 1;
static int dac_selected;    // addressed for writing in this transfer
static uint8_t dac_bytes[32];
static int dac_count;       // bytes of this transfer
static uint16_t dac_code[4];
static avr_irq_t *twi_in;

static void dac_ack(uint8_t addr) {
    avr_raise_irq(twi_in, avr_twi_irq_msg(TWI_COND_ACK, addr, 1));
}

// One data byte of a write transfer; the outputs follow at once (LDAC tied low).
static void dac_byte(uint8_t b) {
    if (dac_count < (int)sizeof dac_bytes)
        dac_bytes[dac_count] = b;
    dac_count++;
    uint8_t first = dac_bytes[0];
    if ((first & 0xC0) == 0x00) {
        // Fast write: pairs 0 0 PD1 PD0 D11..D8, D7..D0 for channels A, B, C, D.
        if (dac_count % 2 == 0) {
            int ch = dac_count / 2 - 1;
            if (ch > 3) {
                logline("dac_error fast write longer than four channels");
                return;
            }
            uint8_t hi = dac_bytes[dac_count - 2];
            if (hi & 0xC0) {
                logline("dac_error fast write byte %d is 0x%02X (command bits inside)", dac_count - 1, hi);
                return;
            }
            dac_code[ch] = (uint16_t)(((hi & 0x0F) << 8) | b);
            logline("dac %c %u %u", 'A' + ch, dac_code[ch], (hi >> 4) & 3);
        }
    } else if ((first & 0xE0) == 0x80 || (first & 0xE0) == 0xC0) {
        // Write VREF (100x ABCD) or write gain (110x ABCD): one byte.
        if (dac_count == 1) {
            logline("%s %u%u%u%u", (first & 0xE0) == 0x80 ? "dac_vref" : "dac_gain",
                    (first >> 3) & 1, (first >> 2) & 1, (first >> 1) & 1, first & 1);
        } else {
            logline("dac_error %d bytes after a one-byte command 0x%02X", dac_count - 1, first);
        }
    } else if (dac_count == 1) {
        logline("dac_error command 0x%02X is not modelled (the sketch does not use it)", first);
    }
}

static void twi_out(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    avr_twi_msg_irq_t m;
    m.u.v = value;
    uint8_t msg = m.u.twi.msg, addr = m.u.twi.addr;
    if (msg & TWI_COND_STOP) {
        if (dac_selected && dac_count > 0 && (dac_bytes[0] & 0xC0) == 0 && dac_count % 2)
            logline("dac_error fast write stopped after %d bytes", dac_count);
        dac_selected = 0;
    }
    if (msg & TWI_COND_START) {
        dac_selected = 0;
        dac_count = 0;
        if (dac_present && (addr >> 1) == MCP4728_ADDRESS) {
            if (addr & 1) {
                logline("dac_error read transfer (not modelled)");
                return; // NACK
            }
            dac_selected = 1;
            dac_ack(addr);
        }
    }
    if ((msg & TWI_COND_WRITE) && dac_selected) {
        dac_byte(m.u.twi.data);
        dac_ack(addr);
    }
}

// ---- the enable line and the LED ------------------------------------------------------------

static int enable_level = -1, led_level = -1;

static void portb_changed(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value; (void)param;
    uint8_t ddr = avr->data[DDRB_ADDR], port = avr->data[PORTB_ADDR];
    int enable = (ddr & port & 0x01) != 0;  // released or low: the pull-down disables
    int led = (ddr & port & 0x20) != 0;
    if (enable != enable_level) {
        enable_level = enable;
        logline("enable %d", enable);
    }
    if (led != led_level) {
        led_level = led;
        logline("led %d", led);
    }
}

// ---- the pty --------------------------------------------------------------------------------

static void open_pty(const char *link_path) {
    master = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (master < 0 || grantpt(master) || unlockpt(master)) {
        perror("microsteer-hil: pseudo-terminal");
        exit(2);
    }
    const char *slave = ptsname(master);
    // Raw, so nothing is echoed or translated before a client sets the port up itself.
    int s = open(slave, O_RDWR | O_NOCTTY);
    struct termios t;
    if (s < 0 || tcgetattr(s, &t)) {
        perror("microsteer-hil: slave end");
        exit(2);
    }
    cfmakeraw(&t);
    cfsetspeed(&t, B115200);
    tcsetattr(s, TCSANOW, &t);
    // Keep one slave descriptor open, so the master never reads EIO between clients: a driver
    // that closes the port and opens it again finds the board as it left it.
    if (link_path) {
        unlink(link_path);
        if (symlink(slave, link_path)) {
            perror("microsteer-hil: --link");
            exit(2);
        }
    }
    printf("pty %s\n", slave);
    fflush(stdout);
}

static void service_pty(void) {
    // Read only what fits, so a fast writer is held back by the pty (like a UART's pace).
    while (in_len < IN_CAP) {
        uint8_t tmp[512];
        size_t room = IN_CAP - in_len;
        ssize_t n = read(master, tmp, room < sizeof tmp ? room : sizeof tmp);
        if (n <= 0)
            break;
        for (ssize_t i = 0; i < n; i++)
            in_buf[(in_head + in_len++) % IN_CAP] = tmp[i];
    }
    feed_one();
    if (out_len > 0) {
        ssize_t n = write(master, out_buf, out_len);
        if (n > 0) {
            memmove(out_buf, out_buf + n, out_len - (size_t)n);
            out_len -= (size_t)n;
        }
    }
}

// ---- main -----------------------------------------------------------------------------------

static uint64_t wall_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void usage(void) {
    fprintf(stderr, "usage: microsteer-hil FIRMWARE.elf --log PATH [--link PATH] "
                    "[--speed realtime|max] [--no-dac]\n");
    exit(2);
}

int main(int argc, char **argv) {
    const char *elf = NULL, *log_path = NULL, *link_path = NULL;
    int realtime = 1;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--log") && i + 1 < argc) log_path = argv[++i];
        else if (!strcmp(argv[i], "--link") && i + 1 < argc) link_path = argv[++i];
        else if (!strcmp(argv[i], "--speed") && i + 1 < argc) {
            const char *s = argv[++i];
            if (!strcmp(s, "max")) realtime = 0;
            else if (!strcmp(s, "realtime")) realtime = 1;
            else usage();
        } else if (!strcmp(argv[i], "--no-dac")) dac_present = 0;
        else if (argv[i][0] != '-' && !elf) elf = argv[i];
        else usage();
    }
    if (!elf || !log_path)
        usage();
    prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (getppid() == 1)
        return 0;

    logf = fopen(log_path, "w");
    if (!logf) {
        perror(log_path);
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw)) {
        fprintf(stderr, "microsteer-hil: cannot read %s\n", elf);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "microsteer-hil: simavr has no atmega328p\n");
        return 2;
    }
    avr_init(avr);
    avr->frequency = FREQUENCY;
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);

    // UART0: no console echo, no sleeping in status polls (both on by default in simavr).
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff, NULL);
    twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT),
                            twi_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), IOPORT_IRQ_PIN_ALL),
                            portb_changed, NULL);

    open_pty(link_path);
    fprintf(logf, "# microsteer-hil %s: atmega328p at %u Hz, %s speed, DAC %s\n", elf, FREQUENCY,
            realtime ? "realtime" : "max", dac_present ? "at 0x60" : "absent");
    for (int ch = 0; ch < 4; ch++)
        logline("dac %c 0 0", 'A' + ch);   // the factory EEPROM content
    portb_changed(NULL, 0, NULL);

    const uint64_t wall0 = wall_ns();
    uint64_t last_flush = wall0;
    const avr_cycle_count_t slice = FREQUENCY / 10000; // 100 us of simulated time
    for (;;) {
        avr_cycle_count_t until = avr->cycle + slice;
        while (avr->cycle < until) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) {
                logline("crash %d", state);
                fflush(logf);
                fprintf(stderr, "microsteer-hil: the simulated CPU stopped (state %d) at %llu ns\n",
                        state, (unsigned long long)now_ns());
                return 3;
            }
        }
        service_pty();
        uint64_t wall = wall_ns();
        if (realtime) {
            uint64_t sim = now_ns();
            if (sim > wall - wall0 + 200000) {
                struct timespec d = {0, (long)(sim - (wall - wall0))};
                nanosleep(&d, NULL);
            }
        }
        if (log_dirty && wall - last_flush > 2000000) {
            fflush(logf);
            log_dirty = 0;
            last_flush = wall;
        }
    }
}
