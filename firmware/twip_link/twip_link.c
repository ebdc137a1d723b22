/* twip_link: see twip_link.h. */
#include "twip_link.h"

#define TX_BUFFER 64u

void twip_link_init(twip_link_t *link, uint32_t baud) {
    link->seq = 0;
    link->bytes_per_s = baud / 10u;
    link->budget_bytes = TX_BUFFER * 1000u;
    link->last_ms = 0;
    link->sent_frames = 0;
    link->skipped_telemetry = 0;
}

uint8_t twip_checksum(const char *body, size_t n) {
    uint8_t cs = 0;
    for (size_t i = 0; i < n; i++) cs ^= (uint8_t)body[i];
    return cs;
}

/* --- a tiny formatter ---------------------------------------------------- */
typedef struct {
    char *buf;
    size_t n;
    int overflow;
} out_t;

static void put_c(out_t *o, char c) {
    if (o->n < TWIP_MAX_LINE) o->buf[o->n++] = c;
    else o->overflow = 1;
}

static void put_s(out_t *o, const char *s) {
    while (s && *s) put_c(o, *s++);
}

static void put_u32(out_t *o, uint32_t v) {
    char tmp[11];
    int i = 0;
    do {
        tmp[i++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (i) put_c(o, tmp[--i]);
}

static void put_i32(out_t *o, int32_t v) {
    if (v < 0) {
        put_c(o, '-');
        put_u32(o, (uint32_t)(-(v + 1)) + 1u);
    } else {
        put_u32(o, (uint32_t)v);
    }
}

/* a fixed-point number with `decimals` digits after the point: -125, 2 -> "-1.25" */
static void put_fixed(out_t *o, int32_t v, uint8_t decimals) {
    uint32_t scale = 1;
    for (uint8_t i = 0; i < decimals; i++) scale *= 10u;
    if (v < 0) put_c(o, '-');
    uint32_t a = v < 0 ? (uint32_t)(-(v + 1)) + 1u : (uint32_t)v;
    put_u32(o, a / scale);
    put_c(o, '.');
    uint32_t frac = a % scale;
    for (uint32_t d = scale / 10u; d > 0; d /= 10u) {
        put_c(o, (char)('0' + (frac / d) % 10u));
    }
}

static const char HEX[] = "0123456789ABCDEF";

/* "$" + body + "*CS\r\n" + NUL; body already in buf+1. */
static size_t finish(twip_link_t *link, out_t *o) {
    if (o->overflow || o->n + 3 > TWIP_MAX_LINE) return 0;
    uint8_t cs = twip_checksum(o->buf + 1, o->n - 1);
    o->buf[o->n++] = '*';
    o->buf[o->n++] = HEX[cs >> 4];
    o->buf[o->n++] = HEX[cs & 0x0F];
    o->buf[o->n++] = '\r';
    o->buf[o->n++] = '\n';
    o->buf[o->n] = '\0';
    link->seq = (uint8_t)(link->seq + 1u);
    link->sent_frames++;
    return o->n;
}

static void head(twip_link_t *link, out_t *o, char kind, uint32_t t_ms) {
    put_c(o, '$');
    put_c(o, kind);
    put_c(o, ',');
    put_u32(o, t_ms);
    put_c(o, ',');
    put_u32(o, link->seq);
}

/* "$T,t,seq,pitch,pwm_l,pwm_r": the fields every telemetry frame has */
static void telemetry_fields(twip_link_t *link, out_t *o, uint32_t t_ms, int32_t pitch_centideg,
                             int16_t pwm_left, int16_t pwm_right) {
    head(link, o, 'T', t_ms);
    put_c(o, ',');
    put_fixed(o, pitch_centideg, 2);
    put_c(o, ',');
    put_i32(o, pwm_left);
    put_c(o, ',');
    put_i32(o, pwm_right);
}

size_t twip_telemetry(twip_link_t *link, char *buf, uint32_t t_ms, int32_t pitch_centideg,
                      int16_t pwm_left, int16_t pwm_right) {
    out_t o = {buf, 0, 0};
    telemetry_fields(link, &o, t_ms, pitch_centideg, pwm_left, pwm_right);
    return finish(link, &o);
}

size_t twip_telemetry_ext(twip_link_t *link, char *buf, uint32_t t_ms, int32_t pitch_centideg,
                          int16_t pwm_left, int16_t pwm_right, int32_t rate_decidps,
                          int32_t enc_left, int32_t enc_right) {
    out_t o = {buf, 0, 0};
    telemetry_fields(link, &o, t_ms, pitch_centideg, pwm_left, pwm_right);
    put_c(&o, ',');
    put_fixed(&o, rate_decidps, 1);
    put_c(&o, ',');
    put_i32(&o, enc_left);
    put_c(&o, ',');
    put_i32(&o, enc_right);
    return finish(link, &o);
}

size_t twip_event(twip_link_t *link, char *buf, uint32_t t_ms, const char *code,
                  const char *text) {
    out_t o = {buf, 0, 0};
    head(link, &o, 'E', t_ms);
    put_c(&o, ',');
    put_s(&o, code);
    if (text && *text) {
        put_c(&o, ',');
        put_s(&o, text);
    }
    return finish(link, &o);
}

size_t twip_ack(twip_link_t *link, char *buf, uint32_t t_ms, char command) {
    out_t o = {buf, 0, 0};
    head(link, &o, 'A', t_ms);
    put_c(&o, ',');
    put_c(&o, command);
    return finish(link, &o);
}

twip_cmd_t twip_command(uint8_t byte) {
    switch (byte) {
        case 'F': case 'B': case 'L': case 'R': case 'S':
        case 'G': case 'O': case 'U': case 'D':
            return (twip_cmd_t)byte;
        default:
            return TWIP_CMD_NONE;
    }
}

int twip_may_send(twip_link_t *link, uint32_t now_ms, size_t n) {
    /* credit in thousandths of a byte, so no fraction is lost between calls */
    uint32_t dt = now_ms - link->last_ms; /* unsigned: survives the millis() wrap */
    link->last_ms = now_ms;
    const uint32_t cap = TX_BUFFER * 1000u;
    uint64_t r = (uint64_t)dt * link->bytes_per_s;
    uint32_t refill = r > cap ? cap : (uint32_t)r;
    link->budget_bytes = (cap - link->budget_bytes < refill) ? cap : link->budget_bytes + refill;
    if (link->budget_bytes >= (uint32_t)n * 1000u) {
        link->budget_bytes -= (uint32_t)n * 1000u;
        return 1;
    }
    link->skipped_telemetry++;
    return 0;
}
