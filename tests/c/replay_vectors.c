/* Replays a stream of firmware-core calls read from stdin through the C core and prints
 * each answer and the state after it, one line each, for tests/test_firmware_vectors.py:
 *   T t_us wheel road              -> abs_rig_fw_tick
 *   F id len hex|- t_us wheel road -> abs_rig_fw_on_frame ("-": a NULL buffer)
 *   D us                           -> abs_rig_fw_note_reply_delay
 * Limits first: L spin_up min over clamp spin_raw min_raw over_raw clamp_raw.
 * With two arguments it reads the first file and writes the second (an emulated Cortex-M
 * opens them on the host through semihosting); else stdin and stdout. A line "#" between
 * streams starts the next stream, with its own L line. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "abs_rig_fw.h"

static FILE *out_file;

static void print_out(const abs_rig_fw *fw, const abs_rig_fw_output *out)
{
    fprintf(out_file, "O %u %u %u", (unsigned)out->brake_pwm, (unsigned)out->drive_pwm, (unsigned)out->state);
    for (uint32_t i = 0; i < out->n_frames; i++) {
        fprintf(out_file, " %x:", (unsigned)out->frames[i].id);
        for (int b = 0; b < 8; b++) {
            fprintf(out_file, "%02x", out->frames[i].data[b]);
        }
    }
    uint32_t values[64];
    size_t n = abs_rig_fw_snapshot(fw, values, 64);
    fprintf(out_file, " S");
    for (size_t i = 0; i < n; i++) {
        fprintf(out_file, " %lu", (unsigned long)values[i]);
    }
    fprintf(out_file, "\n");
}

static int start(FILE *in, abs_rig_fw *fw)
{
    long v[8];
    if (fscanf(in, " L %ld %ld %ld %ld %ld %ld %ld %ld", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7])
        != 8) {
        return 2;
    }
    abs_rig_fw_limits lim = {(int32_t)v[0], (int32_t)v[1], (int32_t)v[2], (uint16_t)v[3], (uint16_t)v[4],
                             (uint16_t)v[5], (uint16_t)v[6], (uint16_t)v[7]};
    return abs_rig_fw_init(fw, &lim) != 0 ? 3 : 0;
}

int main(int argc, char **argv)
{
    static abs_rig_fw fw;
    FILE *in = argc >= 3 ? fopen(argv[1], "r") : stdin;
    out_file = argc >= 3 ? fopen(argv[2], "w") : stdout;
    if (in == NULL || out_file == NULL) {
        return 8;
    }
    int rc = start(in, &fw);
    char kind;
    while (rc == 0 && fscanf(in, " %c", &kind) == 1) {
        abs_rig_fw_output out;
        memset(&out, 0xA5, sizeof out);  /* poisoned: every field the core answers with must be written */
        unsigned long t, wheel, road, id, len;
        if (kind == '#') {
            fprintf(out_file, "#\n");
            rc = start(in, &fw);
        } else if (kind == 'T') {
            if (fscanf(in, "%lu %lu %lu", &t, &wheel, &road) != 3) {
                rc = 4;
                break;
            }
            abs_rig_fw_tick(&fw, (uint32_t)t, (uint32_t)wheel, (uint32_t)road, &out);
            print_out(&fw, &out);
        } else if (kind == 'F') {
            char hex[40];
            if (fscanf(in, "%lu %lu %39s %lu %lu %lu", &id, &len, hex, &t, &wheel, &road) != 6 || len > 16) {
                rc = 5;
                break;
            }
            /* exactly len bytes on the heap of this harness, so that a read past them is a finding */
            uint8_t *data = NULL;
            if (strcmp(hex, "-") != 0) {
                data = malloc(len ? len : 1);
                if (data == NULL) {
                    rc = 9;
                    break;
                }
                for (unsigned long i = 0; i < len; i++) {
                    unsigned byte;
                    sscanf(hex + 2 * i, "%2x", &byte);
                    data[i] = (uint8_t)byte;
                }
            }
            abs_rig_fw_on_frame(&fw, (uint32_t)id, data, (size_t)len, (uint32_t)t, (uint32_t)wheel, (uint32_t)road,
                                &out);
            free(data);
            print_out(&fw, &out);
        } else if (kind == 'D') {
            if (fscanf(in, "%lu", &t) != 1) {
                rc = 6;
                break;
            }
            abs_rig_fw_note_reply_delay(&fw, (uint32_t)t);
        } else {
            rc = 7;
        }
    }
    fclose(out_file);
    return rc;
}
