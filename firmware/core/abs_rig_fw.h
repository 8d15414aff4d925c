/* The abs-rig firmware's core: the contract's state machine, the watchdog, the overspeed
 * trip, the duty clamp, full brake below the minimum speed, STOPPED, the stale-command
 * rule, the E2E check of every BrakeCommand, the bad-frame counter and the frame schedule
 * (firmware_protocol/README.md, docs/firmware.md).
 *
 * Integer only, no heap, no operating-system call; all state in one struct the caller owns.
 * The hardware layer (a board's port, or rig-sim) calls abs_rig_fw_on_frame for every frame
 * it receives and abs_rig_fw_tick once a millisecond, each with its clock in microseconds
 * (32 bits, wrapping) and both encoder counters (32 bits, wrapping), in time order; it sends
 * the frames of the output in order and sets the two PWM outputs. rig_sim/firmware_core.py
 * is the same core in Python, kept equal byte for byte by tests/test_firmware_core_diff.py. */
#ifndef ABS_RIG_FW_H
#define ABS_RIG_FW_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "abs_rig_e2e.h"

#ifdef __cplusplus
extern "C" {
#endif

#define ABS_RIG_FW_SPEED_WINDOW_TICKS 10u   /* contract.SPEED_WINDOW_TICKS */
#define ABS_RIG_FW_MAX_FRAMES 3u            /* at most RigStatus, RigTiming and RigThresholds in one tick */
#define ABS_RIG_FW_PWM_LEVELS 4095u

/* The limits as the integers the firmware compares with (contract.FirmwareLimits, converted
 * once by Python: rig_sim/firmware_limits.py writes them as a header for a board). */
typedef struct {
    int32_t spin_up_counts;     /* road counts over the speed window at which SPIN_UP ends */
    int32_t min_speed_counts;   /* BRAKING below this: full brake */
    int32_t overspeed_counts;   /* above this: the trip */
    uint16_t brake_clamp_pwm;   /* the largest brake PWM it applies */
    uint16_t spin_up_raw;       /* RigThresholds' raw values */
    uint16_t min_speed_raw;
    uint16_t overspeed_raw;
    uint16_t brake_clamp_raw;
} abs_rig_fw_limits;

typedef struct {
    uint32_t id;
    uint8_t data[8];
} abs_rig_fw_frame;

/* What one call hands the hardware layer. */
typedef struct {
    uint32_t n_frames;
    abs_rig_fw_frame frames[ABS_RIG_FW_MAX_FRAMES];
    uint16_t brake_pwm;         /* 0..ABS_RIG_FW_PWM_LEVELS, in force from this call on */
    uint16_t drive_pwm;
    uint8_t state;              /* RigStatus.State after the call (a board may show it) */
} abs_rig_fw_output;

typedef struct {
    abs_rig_fw_limits limits;
    uint8_t state;              /* RigStatus.State */
    bool fault_watchdog;
    bool fault_overspeed;
    uint8_t bad_frames;         /* saturating at 255 */
    bool bad_since_status;
    uint16_t brake_pwm;
    uint16_t drive_pwm;
    uint16_t cmd_brake_raw;     /* the last usable command's duties, raw 12-bit */
    uint16_t cmd_drive_raw;
    uint32_t ticks;
    uint32_t road_window[ABS_RIG_FW_SPEED_WINDOW_TICKS];
    bool window_filled;
    int32_t road_speed_counts;  /* road counts over the last window */
    bool standstill_anchored;
    uint32_t standstill_anchor;
    uint32_t standstill_held;
    bool has_last_cycle;
    uint16_t last_cycle;
    bool new_session;
    uint32_t last_accept_us;
    bool has_command;
    uint32_t last_command_us;
    uint32_t replies;
    uint32_t reply_delay_last_us;
    uint32_t reply_delay_max_us;
    uint32_t other_frames;
    abs_rig_e2e_checker e2e;
    uint32_t rx_status[6];      /* every BrakeCommand's E2E status, counted (abs_rig_e2e_status) */
    uint32_t rx_wrong_length;
    uint32_t rx_undefined_value;
    uint32_t rx_stale;
    uint8_t tx_counter[4];      /* WheelEncoders, RigStatus, RigTiming, RigThresholds */
} abs_rig_fw;

/* 0, or -1 when fw or limits is NULL or the limits are out of order
 * (0 < min_speed < spin_up <= overspeed, clamp <= 4095). */
int abs_rig_fw_init(abs_rig_fw *fw, const abs_rig_fw_limits *limits);

/* A frame received at t_us; wheel and road: the counters sampled then (they go into the
 * reply). data may be NULL or of any length: refused and counted, never read past. */
void abs_rig_fw_on_frame(abs_rig_fw *fw, uint32_t id, const uint8_t *data, size_t length, uint32_t t_us,
                         uint32_t wheel_count, uint32_t road_count, abs_rig_fw_output *out);

/* The 1 ms timer. */
void abs_rig_fw_tick(abs_rig_fw *fw, uint32_t t_us, uint32_t wheel_count, uint32_t road_count,
                     abs_rig_fw_output *out);

/* The hardware layer's measure of the last reply, received to queued (RigTiming). */
void abs_rig_fw_note_reply_delay(abs_rig_fw *fw, uint32_t delay_us);

/* sizeof(abs_rig_fw), for a caller that cannot see the struct (ctypes). */
size_t abs_rig_fw_size(void);

/* The state a differential test compares, in rig_sim/firmware_core.py STATE_FIELDS' order;
 * returns how many values (at most n are written). */
size_t abs_rig_fw_snapshot(const abs_rig_fw *fw, uint32_t *values, size_t n);

#ifdef __cplusplus
}
#endif

#endif
