/* The C firmware core's own cost: N ticks, each with one command, timed with the host's
 * monotonic clock; prints ns per tick + command. For python -m rig_sim.firmware_bench. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "abs_rig.h"
#include "abs_rig_e2e.h"
#include "abs_rig_fw.h"

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 0;
    static abs_rig_fw fw;
    if (argc != 10) {
        fprintf(stderr, "usage: bench_core N spin_up min over clamp spin_raw min_raw over_raw clamp_raw\n");
        return 2;
    }
    const abs_rig_fw_limits limits = {(int32_t)atol(argv[2]), (int32_t)atol(argv[3]), (int32_t)atol(argv[4]),
                                      (uint16_t)atol(argv[5]), (uint16_t)atol(argv[6]), (uint16_t)atol(argv[7]),
                                      (uint16_t)atol(argv[8]), (uint16_t)atol(argv[9])};
    if (abs_rig_fw_init(&fw, &limits) != 0) {
        return 2;
    }
    abs_rig_fw_output out;
    uint8_t frame[8];
    volatile uint32_t sink = 0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 1; k <= n; k++) {
        uint32_t t = (uint32_t)k * 1000u, road = (uint32_t)k * 100u;
        abs_rig_fw_tick(&fw, t, road, road, &out);
        struct abs_rig_brake_command_t cmd = {.counter = (uint8_t)(k % 15), .request = 2,
                                              .cycle_counter = (uint16_t)(k % 4096), .brake_duty = 2000};
        abs_rig_brake_command_pack(frame, &cmd, sizeof frame);
        abs_rig_e2e_protect(ABS_RIG_BRAKE_COMMAND_E2E_DATA_ID, frame, sizeof frame);
        abs_rig_fw_on_frame(&fw, ABS_RIG_BRAKE_COMMAND_FRAME_ID, frame, sizeof frame, t + 300u, road, road, &out);
        sink += out.brake_pwm + out.n_frames;
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)n;
    printf("%.1f %u\n", ns, (unsigned)sink);
    return 0;
}
