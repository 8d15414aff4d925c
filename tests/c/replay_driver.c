/* rig_sim/c/replay.c driven from text, for tests/test_replay_c.py under the sanitizers.
 * stdin: the plant's fields in replay.h's order (doubles as C99 hex floats, quantise as an
 * integer), then the number of commands and one line each (t request brake drive), then
 * the number of replies wanted and one line each (index reset wheel road). stdout: one
 * line of both angles (hex floats) per reply written. No heap: the sizes are bounded. */
#include <stdint.h>
#include <stdio.h>

#include "replay.h"

#define MAX_COMMANDS 40000

static double t_s[MAX_COMMANDS], brake[MAX_COMMANDS], drive[MAX_COMMANDS];
static int32_t request[MAX_COMMANDS];
static int64_t reply_index[MAX_COMMANDS];
static uint8_t reset[MAX_COMMANDS];
static double reset_wheel[MAX_COMMANDS], reset_road[MAX_COMMANDS], wheel[MAX_COMMANDS], road[MAX_COMMANDS];

int main(void)
{
    rig_replay_plant p;
    double *before_quantise[] = {&p.r1, &p.r2, &p.inv_fade, &p.inv_eps, &p.mg, &p.m10, &p.m20, &p.d1, &p.d2,
                                 &p.lever, &p.sin_phi, &p.cos_phi, &p.inv_j1, &p.inv_j2, &p.lag, &p.min_speed_mps,
                                 &p.c1, &p.c2, &p.c3, &p.c4, &p.a, &p.p, &p.stall_torque_nm,
                                 &p.no_load_speed_radps, &p.brake_gain_nm, &p.brake_offset_nm,
                                 &p.brake_dead_zone_duty, &p.duty_clamp};
    double *after_quantise[] = {&p.pwm_levels, &p.spin_up_radps, &p.min_speed_radps, &p.overspeed_radps,
                                &p.period_s, &p.step_slack, &p.watchdog_timeout_s, &p.stopped_speed_radps,
                                &p.stopped_hold_s};
    for (size_t i = 0; i < sizeof before_quantise / sizeof *before_quantise; i++) {
        if (scanf("%la", before_quantise[i]) != 1) {
            return 2;
        }
    }
    if (scanf("%d", &p.quantise) != 1) {
        return 2;
    }
    for (size_t i = 0; i < sizeof after_quantise / sizeof *after_quantise; i++) {
        if (scanf("%la", after_quantise[i]) != 1) {
            return 2;
        }
    }
    long long n = 0, wanted = 0;
    if (scanf("%lld", &n) != 1 || n < 0 || n > MAX_COMMANDS) {
        return 2;
    }
    for (long long i = 0; i < n; i++) {
        if (scanf("%la %d %la %la", &t_s[i], &request[i], &brake[i], &drive[i]) != 4) {
            return 2;
        }
    }
    if (scanf("%lld", &wanted) != 1 || wanted < 0 || wanted > MAX_COMMANDS) {
        return 2;
    }
    for (long long j = 0; j < wanted; j++) {
        long long index = 0;
        int flag = 0;
        if (scanf("%lld %d %la %la", &index, &flag, &reset_wheel[j], &reset_road[j]) != 4) {
            return 2;
        }
        reply_index[j] = index;
        reset[j] = (uint8_t)(flag != 0);
    }
    rig_replay_state s;
    rig_replay_init(&s);
    int64_t done = rig_replay(&p, &s, n, t_s, request, brake, drive, wanted, reply_index, reset, reset_wheel,
                              reset_road, wheel, road);
    for (int64_t j = 0; j < done; j++) {
        printf("%a %a\n", wheel[j], road[j]);
    }
    return 0;
}
