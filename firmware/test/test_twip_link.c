/* Host test of the firmware library against the shared vectors (and its
 * command decoding and rate limit). Build: see firmware/Makefile `host-test`. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../twip_link/twip_link.h"

static int failures = 0;
#define CHECK(cond, ...)                      \
    do {                                      \
        if (!(cond)) {                        \
            failures++;                       \
            fprintf(stderr, __VA_ARGS__);     \
            fputc('\n', stderr);              \
        }                                     \
    } while (0)

static int split(char *line, char **cols, int max) {
    int n = 0;
    char *p = line;
    while (n < max) {
        cols[n++] = p;
        char *tab = strchr(p, '\t');
        if (!tab) break;
        *tab = '\0';
        p = tab + 1;
    }
    char *nl = strpbrk(cols[n - 1], "\r\n");
    if (nl) *nl = '\0';
    return n;
}

int main(int argc, char **argv) {
    const char *path = argc > 1 ? argv[1] : "vectors.tsv";
    FILE *f = fopen(path, "r");
    if (!f) {
        perror(path);
        return 2;
    }
    char line[512];
    int checked = 0;
    while (fgets(line, sizeof line, f)) {
        if (line[0] == '#' || line[0] == '\n') continue;
        char *c[10];
        if (split(line, c, 10) != 10) {
            CHECK(0, "bad vector line");
            continue;
        }
        twip_link_t link;
        twip_link_init(&link, 9600);
        link.seq = (uint8_t)atoi(c[2]);
        char buf[TWIP_FRAME_MAX];
        size_t n = 0;
        uint32_t t = (uint32_t)strtoul(c[1], NULL, 10);
        if (!strcmp(c[0], "T")) {
            n = twip_telemetry(&link, buf, t, atol(c[3]), (int16_t)atoi(c[4]), (int16_t)atoi(c[5]));
        } else if (!strcmp(c[0], "TX")) {
            n = twip_telemetry_ext(&link, buf, t, atol(c[3]), (int16_t)atoi(c[4]),
                                   (int16_t)atoi(c[5]), atol(c[6]), (int32_t)strtol(c[7], NULL, 10),
                                   (int32_t)strtol(c[8], NULL, 10));
        } else if (!strcmp(c[0], "E")) {
            n = twip_event(&link, buf, t, c[3], c[4]);
        } else if (!strcmp(c[0], "A")) {
            n = twip_ack(&link, buf, t, c[3][0]);
        } else {
            continue; /* rejection vectors are the decoder's (Python) business */
        }
        size_t want = strlen(c[9]);
        CHECK(n == want + 2, "%s: length %zu, want %zu", c[9], n, want + 2);
        CHECK(n >= 2 && strncmp(buf, c[9], want) == 0 && !strcmp(buf + want, "\r\n"),
              "encoded %s, want %s", buf, c[9]);
        CHECK(link.seq == (uint8_t)(atoi(c[2]) + 1), "%s: seq not advanced", c[9]);
        checked++;
    }
    fclose(f);
    CHECK(checked >= 20, "only %d vectors checked", checked);

    /* commands */
    const char *cmds = "FBLRSGOUD";
    for (const char *p = cmds; *p; p++) CHECK(twip_command((uint8_t)*p) == *p, "command %c", *p);
    CHECK(twip_command('x') == TWIP_CMD_NONE && twip_command('\n') == TWIP_CMD_NONE,
          "non-commands must be ignored");

    /* the 128-byte line limit */
    twip_link_t link;
    twip_link_init(&link, 9600);
    char big[200];
    memset(big, 'x', sizeof big - 1);
    big[sizeof big - 1] = '\0';
    char buf[TWIP_FRAME_MAX];
    CHECK(twip_event(&link, buf, 1, "NOTE", big) == 0 && link.seq == 0,
          "an overlong frame must not be built");

    /* rate limit: 9600 bit/s carries ~960 bytes/s; 33-byte frames at most ~29 Hz */
    twip_link_init(&link, 9600);
    int sent = 0;
    for (uint32_t ms = 0; ms < 10000; ms += 10) sent += twip_may_send(&link, ms, 33); /* 100 Hz */
    CHECK(sent >= 280 && sent <= 295, "sent %d frames in 10 s at 9600 bit/s", sent);
    twip_link_init(&link, 115200);
    link.last_ms = 0xFFFFFF00u; /* across the millis() wrap */
    sent = 0;
    for (uint32_t i = 0, ms = 0xFFFFFF00u; i < 1000; i++, ms += 5) sent += twip_may_send(&link, ms, 33);
    CHECK(sent == 1000, "115200 bit/s must carry 200 Hz (sent %d of 1000)", sent);

    if (failures) {
        fprintf(stderr, "%d failures\n", failures);
        return 1;
    }
    printf("twip_link host test: %d vectors, commands, line limit, rate limit: ok\n", checked);
    return 0;
}
