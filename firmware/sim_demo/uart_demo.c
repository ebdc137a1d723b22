/* A bare-metal ATmega328P program (no Arduino core) that speaks TWIP/1 through
 * the twip_link library on UART0: BOOT, then 25 Hz telemetry of a synthetic
 * pitch. Used to run the firmware library under simavr (docs/hardware.md). */
#include <avr/io.h>
#include <util/delay.h>

#include "twip_link.h"

#define BAUD 9600UL
#define UBRR_VALUE ((F_CPU / (16UL * BAUD)) - 1)

static void uart_init(void) {
    UBRR0H = (uint8_t)(UBRR_VALUE >> 8);
    UBRR0L = (uint8_t)UBRR_VALUE;
    UCSR0B = (1 << TXEN0) | (1 << RXEN0);
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00); /* 8N1 */
}

static void uart_write(const char *s, size_t n) {
    for (size_t i = 0; i < n; i++) {
        while (!(UCSR0A & (1 << UDRE0))) {
        }
        UDR0 = (uint8_t)s[i];
    }
}

int main(void) {
    twip_link_t link;
    char buf[TWIP_FRAME_MAX];
    uart_init();
    twip_link_init(&link, BAUD);
    uint32_t t_ms = 0;
    size_t n = twip_event(&link, buf, t_ms, "BOOT", "uart_demo");
    uart_write(buf, n);
    for (uint16_t i = 0; i < 250; i++) {
        _delay_ms(40);
        t_ms += 40;
        int32_t pitch = (int32_t)((i * 37u) % 1000u) - 500; /* sawtooth, 1/100 deg */
        n = twip_telemetry(&link, buf, t_ms, pitch, (int16_t)(pitch / 4), (int16_t)(-pitch / 4));
        uart_write(buf, n);
    }
    for (;;) {
    }
}
