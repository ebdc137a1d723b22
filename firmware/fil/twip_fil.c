/* twip_fil: firmware in the loop. Runs a sketch's ELF on a simulated
 * ATmega328P (libsimavr, 16 MHz) and gives it its world, one lockstep step
 * at a time, over stdin/stdout:
 *
 *   request  (host -> harness): struct fil_req, then n_rx UART bytes
 *   reply    (harness -> host): struct fil_rep, then n_tx UART bytes
 *
 * Per request the AVR runs `cycles` cycles with the MPU6050's inputs held at
 * the request's specific force and rate, the wheel encoders walked to the
 * request's quadrature states (edges spread evenly over the step), and the
 * request's bytes queued for the UART's receiver (simavr paces reception at
 * the configured baud). The reply carries the motor duty read from the
 * hardware (timer0 compare registers and COM bits for D5/D6, IN1..IN4 from
 * PORTD/PORTB), UART0's baud registers (UBRR0, U2X0, TXEN0) and the bytes
 * the UART sent during the step. `cycles == 0`
 * ends the session. Wiring (docs/hardware.md): ENA D5 (OC0B), IN1 D7, IN2 D8,
 * ENB D6 (OC0A), IN3 D9, IN4 D10; encoders A/B: left D2 (INT0)/D4, right D3
 * (INT1)/D12; MPU6050 at 0x68 on TWI.
 */
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"

#include "mpu6050.h"

#define F_CPU_HZ 16000000u
/* ATmega328P data-space addresses */
#define R_PORTB 0x25
#define R_PORTD 0x2B
#define R_TCCR0A 0x44
#define R_OCR0A 0x47
#define R_OCR0B 0x48
#define R_UCSR0A 0xC0
#define R_UCSR0B 0xC1
#define R_UBRR0L 0xC4
#define R_UBRR0H 0xC5
#define COM0A1 (1 << 7)
#define COM0B1 (1 << 5)

#pragma pack(push, 1)
struct fil_req {
    uint32_t cycles;      /* to run this step; 0 = quit */
    float acc_g[3];       /* specific force at the chip, chip axes, g */
    float gyro_dps[3];    /* rate about the chip axes, deg/s */
    int32_t enc_q[2];     /* quadrature state index, left and right */
    uint16_t n_rx;        /* UART bytes that follow */
};
struct fil_rep {
    uint64_t cycle;       /* AVR cycle count at the end of the step */
    int16_t duty[2];      /* signed duty, left/right, 1/256 units (+ = IN1 high, IN2 low) */
    uint8_t tccr0a, ocr0a, ocr0b, portd, portb;
    uint8_t mpu_awake;    /* PWR_MGMT_1 SLEEP bit clear */
    uint8_t mpu_config;   /* CONFIG (DLPF) as the sketch set it */
    uint8_t state;        /* simavr cpu state */
    uint32_t twi_reads;   /* MPU6050 bytes read by the sketch so far */
    uint16_t ubrr0;       /* UART0's baud divisor as the sketch set it (UBRR0H:UBRR0L) */
    uint8_t ucsr0a, ucsr0b; /* U2X0 (bit 1: divisor 8, else 16); TXEN0 (bit 3) */
    uint16_t n_tx;        /* UART bytes that follow */
};
#pragma pack(pop)

static uint8_t tx_buf[4096];
static size_t tx_len;
static uint8_t rx_buf[4096];
static size_t rx_len;
static int rx_xoff;

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (tx_len < sizeof tx_buf) tx_buf[tx_len++] = (uint8_t)value;
}
static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    (void)param;
    rx_xoff = 0;
}
static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    rx_xoff = value != 0;
}

static int read_full(int fd, void *buf, size_t n) {
    uint8_t *p = buf;
    while (n) {
        ssize_t r = read(fd, p, n);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return -1;
        p += r;
        n -= (size_t)r;
    }
    return 0;
}
static int write_full(int fd, const void *buf, size_t n) {
    const uint8_t *p = buf;
    while (n) {
        ssize_t r = write(fd, p, n);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return -1;
        p += r;
        n -= (size_t)r;
    }
    return 0;
}

/* Gray-code quadrature: state q -> (A, B); A leads B going forward. */
static int enc_a(int32_t q) { return (int)(((q + 1) >> 1) & 1); }
static int enc_b(int32_t q) { return (int)((q >> 1) & 1); }

struct encoder {
    avr_irq_t *a, *b;
    char port_a, port_b;
    uint8_t bit_a, bit_b;
    int32_t q;
};

/* The encoders drive their pins harder than the sketch's pull-ups: each level
 * is also the port's "external" value, or simavr would pull an input pin with
 * its PORT bit set back to 1 on every PORT write (a false edge). */
static avr_t *g_avr;
static avr_ioport_external_t ext_d = {.name = 'D'}, ext_b = {.name = 'B'};

static void pin_drive(char port, uint8_t bit, avr_irq_t *irq, int level) {
    avr_ioport_external_t *e = port == 'D' ? &ext_d : &ext_b;
    e->mask |= (uint8_t)(1u << bit);
    if (level)
        e->value |= (uint8_t)(1u << bit);
    else
        e->value &= (uint8_t)~(1u << bit);
    avr_ioctl(g_avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), e);
    avr_raise_irq(irq, (uint32_t)level);
}

static void enc_set(struct encoder *e, int32_t q) {
    e->q = q;
    pin_drive(e->port_a, e->bit_a, e->a, enc_a(q));
    pin_drive(e->port_b, e->bit_b, e->b, enc_b(q));
}

static int16_t motor_duty(const avr_t *avr, uint8_t com_bit, uint8_t ocr_addr, int en_pin_high,
                          int in_a, int in_b) {
    int d;
    if (avr->data[R_TCCR0A] & com_bit)
        d = avr->data[ocr_addr] + 1; /* fast PWM, non-inverting: (OCR + 1) / 256 */
    else
        d = en_pin_high ? 256 : 0;
    if (in_a == in_b) return 0; /* brake (both equal): no drive voltage */
    return (int16_t)(in_a ? d : -d);
}

static int run_cycles(avr_t *avr, uint64_t until) {
    int st = cpu_Running;
    while (avr->cycle < until) {
        st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) break;
    }
    return st;
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: twip_fil FIRMWARE.elf (lockstep protocol on stdin/stdout)\n");
        return 2;
    }
    /* the protocol keeps stdout to itself: simavr's own messages go to stderr */
    int out = dup(1);
    dup2(2, 1);
    elf_firmware_t f;
    memset(&f, 0, sizeof f);
    if (elf_read_firmware(argv[1], &f) != 0) {
        fprintf(stderr, "twip_fil: %s: not a readable AVR ELF file\n", argv[1]);
        return 1;
    }
    avr_t *avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "twip_fil: simavr has no atmega328p core\n");
        return 1;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    f.frequency = F_CPU_HZ;
    avr_load_firmware(avr, &f);
    avr->frequency = F_CPU_HZ;

    uint32_t flags = 0; /* no console echo, no usleep when the sketch polls UCSR0A */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff_hook, NULL);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);

    mpu6050_t mpu;
    mpu6050_init(avr, &mpu, 0x68);

    g_avr = avr;
    struct encoder enc[2] = {
        {avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 2),
         avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 4), 'D', 'D', 2, 4, 0},
        {avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), 3),
         avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 4), 'D', 'B', 3, 4, 0},
    };
    enc_set(&enc[0], 0);
    enc_set(&enc[1], 0);

    for (;;) {
        struct fil_req rq;
        if (read_full(0, &rq, sizeof rq) != 0) return 0; /* host went away */
        if (rq.n_rx > sizeof rx_buf - rx_len) {
            fprintf(stderr, "twip_fil: receive queue overflow\n");
            return 1;
        }
        if (rq.n_rx && read_full(0, rx_buf + rx_len, rq.n_rx) != 0) return 0;
        rx_len += rq.n_rx;
        if (rq.cycles == 0) return 0;

        mpu6050_sample(&mpu, rq.acc_g, rq.gyro_dps, (double)rq.cycles / F_CPU_HZ);
        /* the receiver takes what its FIFO has room for; simavr paces it at the baud */
        size_t fed = 0;
        while (fed < rx_len && !rx_xoff) avr_raise_irq(uart_in, rx_buf[fed++]);
        memmove(rx_buf, rx_buf + fed, rx_len - fed);
        rx_len -= fed;

        /* encoder edges: one quadrature step at a time, spread over the step */
        int32_t steps[2] = {rq.enc_q[0] - enc[0].q, rq.enc_q[1] - enc[1].q};
        int32_t n_edges = abs(steps[0]) + abs(steps[1]);
        uint64_t start = avr->cycle, end = start + rq.cycles;
        int st = cpu_Running;
        for (int32_t i = 0; i < n_edges && st != cpu_Crashed && st != cpu_Done; i++) {
            st = run_cycles(avr, start + (uint64_t)rq.cycles * (uint64_t)(i + 1) /
                                             (uint64_t)(n_edges + 1));
            int w = (steps[0] != 0 && (steps[1] == 0 || i % 2 == 0)) ? 0 : 1;
            int32_t dir = steps[w] > 0 ? 1 : -1;
            enc_set(&enc[w], enc[w].q + dir);
            steps[w] -= dir;
        }
        if (st != cpu_Crashed && st != cpu_Done) st = run_cycles(avr, end);

        uint8_t pd = avr->data[R_PORTD], pb = avr->data[R_PORTB];
        struct fil_rep rp;
        memset(&rp, 0, sizeof rp);
        rp.cycle = avr->cycle;
        /* left: ENA D5 = PD5 / OC0B, IN1 D7 = PD7, IN2 D8 = PB0 */
        rp.duty[0] = motor_duty(avr, COM0B1, R_OCR0B, (pd >> 5) & 1, (pd >> 7) & 1, pb & 1);
        /* right: ENB D6 = PD6 / OC0A, IN3 D9 = PB1, IN4 D10 = PB2 */
        rp.duty[1] = motor_duty(avr, COM0A1, R_OCR0A, (pd >> 6) & 1, (pb >> 1) & 1,
                                (pb >> 2) & 1);
        rp.tccr0a = avr->data[R_TCCR0A];
        rp.ocr0a = avr->data[R_OCR0A];
        rp.ocr0b = avr->data[R_OCR0B];
        rp.portd = pd;
        rp.portb = pb;
        rp.mpu_awake = mpu6050_awake(&mpu);
        rp.mpu_config = mpu.reg[MPU_CONFIG];
        rp.state = (uint8_t)st;
        rp.twi_reads = mpu.bytes_read;
        rp.ubrr0 = (uint16_t)(((avr->data[R_UBRR0H] & 0x0F) << 8) | avr->data[R_UBRR0L]);
        rp.ucsr0a = avr->data[R_UCSR0A];
        rp.ucsr0b = avr->data[R_UCSR0B];
        rp.n_tx = (uint16_t)tx_len;
        if (write_full(out, &rp, sizeof rp) != 0 || write_full(out, tx_buf, tx_len) != 0)
            return 0;
        tx_len = 0;
        if (st == cpu_Crashed) {
            fprintf(stderr, "twip_fil: the firmware crashed at cycle %llu\n",
                    (unsigned long long)avr->cycle);
            return 1;
        }
    }
}
