/* twip_link: the robot side of the TWIP/1 serial protocol (docs/protocol.md).
 *
 * Encodes $T, $E and $A frames with the NMEA-style XOR checksum and the
 * shared 0..255 `seq` counter, decodes the one-byte host commands, and
 * rate-limits telemetry to what the link's baud rate carries (8N1: 10 bits
 * per byte). No heap, no printf (avr-libc's has no %f), no Arduino
 * dependency: frames are built into a caller's buffer and written with the
 * caller's function, so it runs on an ATmega328P and compiles on a PC.
 */
#ifndef TWIP_LINK_H
#define TWIP_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TWIP_MAX_LINE 128 /* bytes between '$' and the end of the checksum */
#define TWIP_FRAME_MAX (TWIP_MAX_LINE + 3) /* + "\r\n" and a terminating NUL */

typedef enum {
    TWIP_CMD_NONE = 0,
    TWIP_CMD_FORWARD = 'F',
    TWIP_CMD_BACKWARD = 'B',
    TWIP_CMD_LEFT = 'L',
    TWIP_CMD_RIGHT = 'R',
    TWIP_CMD_STOP = 'S',
    TWIP_CMD_GRIP = 'G',
    TWIP_CMD_OPEN = 'O',
    TWIP_CMD_LIFT = 'U',
    TWIP_CMD_LOWER = 'D'
} twip_cmd_t;

typedef struct {
    uint8_t seq;            /* next frame's seq: +1 per frame of any type */
    uint32_t bytes_per_s;   /* baud / 10 */
    uint32_t budget_bytes;  /* token bucket for telemetry, in 1/1000 byte */
    uint32_t last_ms;
    uint32_t sent_frames;
    uint32_t skipped_telemetry;
} twip_link_t;

void twip_link_init(twip_link_t *link, uint32_t baud);

/* XOR of every byte of `body` (the bytes between '$' and '*'). */
uint8_t twip_checksum(const char *body, size_t n);

/* Frame builders: write "$...*CS\r\n" and a NUL into buf (at least
 * TWIP_FRAME_MAX bytes), advance the link's seq, return the length (0 if the
 * frame would pass the 128-byte line limit). Pitch and rate are given in
 * hundredths / tenths so no floating point formatting is needed. */
size_t twip_telemetry(twip_link_t *link, char *buf, uint32_t t_ms, int32_t pitch_centideg,
                      int16_t pwm_left, int16_t pwm_right);
size_t twip_telemetry_ext(twip_link_t *link, char *buf, uint32_t t_ms, int32_t pitch_centideg,
                          int16_t pwm_left, int16_t pwm_right, int32_t rate_decidps,
                          int32_t enc_left, int32_t enc_right);
size_t twip_event(twip_link_t *link, char *buf, uint32_t t_ms, const char *code,
                  const char *text);
size_t twip_ack(twip_link_t *link, char *buf, uint32_t t_ms, char command);

/* The command a received byte stands for, or TWIP_CMD_NONE (ignore it). */
twip_cmd_t twip_command(uint8_t byte);

/* Telemetry rate limit: may a frame of `n` bytes go out at `now_ms` without
 * queueing behind the UART? Refills at baud/10 bytes per second, up to one
 * 64-byte transmit buffer. Call once per candidate sample; counts skips. */
int twip_may_send(twip_link_t *link, uint32_t now_ms, size_t n);

#ifdef __cplusplus
}
#endif
#endif
