#include "abs_rig_fw.h"

#include <string.h>

#include "abs_rig.h"

enum {
    ST_IDLE = ABS_RIG_RIG_STATUS_STATE_IDLE_CHOICE,
    ST_SPIN_UP = ABS_RIG_RIG_STATUS_STATE_SPIN_UP_CHOICE,
    ST_BRAKING = ABS_RIG_RIG_STATUS_STATE_BRAKING_CHOICE,
    ST_FULL_BRAKE = ABS_RIG_RIG_STATUS_STATE_FULL_BRAKE_CHOICE,
    ST_STOPPED = ABS_RIG_RIG_STATUS_STATE_STOPPED_CHOICE,
    ST_SAFE = ABS_RIG_RIG_STATUS_STATE_SAFE_CHOICE
};

enum {
    REQ_SPIN_UP = ABS_RIG_BRAKE_COMMAND_REQUEST_SPIN_UP_CHOICE,
    REQ_FULL_BRAKE = ABS_RIG_BRAKE_COMMAND_REQUEST_FULL_BRAKE_CHOICE,
    REQ_RELEASE = ABS_RIG_BRAKE_COMMAND_REQUEST_RELEASE_CHOICE,
    REQ_RESET = ABS_RIG_BRAKE_COMMAND_REQUEST_RESET_CHOICE,
    REQUESTS = 6
};

enum { TX_ENCODERS = 0, TX_STATUS = 1, TX_TIMING = 2, TX_THRESHOLDS = 3 };

#define WATCHDOG_US 50000u          /* contract.WATCHDOG_TIMEOUT_S */
#define SESSION_GAP_US WATCHDOG_US
#define STATUS_EVERY_TICKS 10u      /* RigStatus' and RigTiming's GenMsgCycleTime */
#define THRESHOLDS_EVERY_TICKS 100u /* RigThresholds' */
#define STANDSTILL_MAX_COUNTS 2     /* contract.STANDSTILL_MAX_COUNTS */
#define STANDSTILL_TICKS 500u       /* contract.STANDSTILL_TICKS */
#define COUNTER_MODULO 15u
#define COUNT_MASK 0x3FFFu          /* WheelEncoders carries the counters' low 14 bits */
#define FIRMWARE_TIME_MODULO_MS 65536u
#define REPLIES_MODULO 4096u
#define REPLY_DELAY_MAX_US 4095u
#define SEQUENCE_MODULO 4096u
#define DRIVE_REPORT_LEVELS 255u
#define BAD_FRAMES_MAX 255u

static bool active(uint8_t state)
{
    return state == ST_SPIN_UP || state == ST_BRAKING || state == ST_FULL_BRAKE;
}

/* Signed difference of two wrapping 32-bit counters, shortest way round: the difference's
 * bits read as int32_t, which C11 defines as two's complement (7.20.1.1), with no
 * implementation-defined conversion of an out-of-range unsigned value. */
static int32_t delta32(uint32_t now, uint32_t before)
{
    uint32_t d = now - before;
    int32_t signed_d;
    memcpy(&signed_d, &d, sizeof signed_d);
    return signed_d;
}

int abs_rig_fw_init(abs_rig_fw *fw, const abs_rig_fw_limits *limits)
{
    if (fw == NULL || limits == NULL) {
        return -1;
    }
    if (!(0 < limits->min_speed_counts && limits->min_speed_counts < limits->spin_up_counts
          && limits->spin_up_counts <= limits->overspeed_counts && limits->brake_clamp_pwm <= ABS_RIG_FW_PWM_LEVELS)) {
        return -1;
    }
    *fw = (abs_rig_fw){0};
    fw->limits = *limits;
    fw->state = ST_IDLE;
    fw->new_session = true;
    abs_rig_e2e_checker_init(&fw->e2e, ABS_RIG_BRAKE_COMMAND_E2E_MAX_DELTA_COUNTER);
    return 0;
}

static void begin(abs_rig_fw_output *out)
{
    out->n_frames = 0;
}

static void finish(const abs_rig_fw *fw, abs_rig_fw_output *out)
{
    out->brake_pwm = fw->brake_pwm;
    out->drive_pwm = fw->drive_pwm;
    out->state = fw->state;
}

static uint8_t next_counter(abs_rig_fw *fw, int stream)
{
    uint8_t counter = fw->tx_counter[stream];
    fw->tx_counter[stream] = (uint8_t)((counter + 1u) % COUNTER_MODULO);
    return counter;
}

static abs_rig_fw_frame *add_frame(abs_rig_fw_output *out, uint32_t id)
{
    abs_rig_fw_frame *frame = &out->frames[out->n_frames++];
    frame->id = id;
    return frame;
}

static void apply_outputs(abs_rig_fw *fw)
{
    /* Each output from the state alone; the drive's raw duty is 12 bits, never above the PWM's levels. */
    uint16_t clamp = fw->limits.brake_clamp_pwm;
    fw->drive_pwm = fw->state == ST_SPIN_UP ? fw->cmd_drive_raw : 0u;
    fw->brake_pwm = fw->state == ST_FULL_BRAKE ? clamp
                    : fw->state == ST_BRAKING ? (fw->cmd_brake_raw < clamp ? fw->cmd_brake_raw : clamp) : 0u;
}

static void standstill_reset(abs_rig_fw *fw)
{
    fw->standstill_anchored = false;
    fw->standstill_held = 0;
}

/* contract.Standstill: true once the counter has stayed within STANDSTILL_MAX_COUNTS of
 * where it stood for STANDSTILL_TICKS. */
static bool standstill_update(abs_rig_fw *fw, uint32_t count)
{
    int32_t moved = delta32(count, fw->standstill_anchor);
    if (!fw->standstill_anchored || moved > STANDSTILL_MAX_COUNTS || moved < -STANDSTILL_MAX_COUNTS) {
        fw->standstill_anchored = true;
        fw->standstill_anchor = count;
        fw->standstill_held = 0;
        return false;
    }
    if (fw->standstill_held < STANDSTILL_TICKS) {
        fw->standstill_held++;
    }
    return fw->standstill_held >= STANDSTILL_TICKS;
}

static void enter_full_brake(abs_rig_fw *fw)
{
    fw->state = ST_FULL_BRAKE;
    standstill_reset(fw);
    apply_outputs(fw);
}

static void enter_safe(abs_rig_fw *fw)
{
    fw->state = ST_SAFE;
    standstill_reset(fw);
    apply_outputs(fw);
}

static void bad_frame(abs_rig_fw *fw)
{
    if (fw->bad_frames < BAD_FRAMES_MAX) {
        fw->bad_frames++;
    }
    fw->bad_since_status = true;
}

static void command(abs_rig_fw *fw, uint8_t request, uint16_t brake_raw, uint16_t drive_raw, uint32_t t_us)
{
    uint8_t state = fw->state;  /* each request is judged on the state it arrived in */
    fw->has_command = true;
    fw->last_command_us = t_us;
    /* RESET: not until the road wheel has stopped after a trip; in IDLE there is nothing to reset. */
    if (request == REQ_RESET && state != ST_IDLE && !(state == ST_SAFE && fw->fault_overspeed)) {
        fw->state = ST_IDLE;
        fw->fault_watchdog = false;
        fw->bad_frames = 0;
    }
    if (request == REQ_RELEASE && active(state)) {
        fw->state = ST_IDLE;
    }
    if (request == REQ_SPIN_UP && state == ST_IDLE) {
        fw->state = ST_SPIN_UP;
    }
    if (request == REQ_FULL_BRAKE && state == ST_BRAKING) {
        enter_full_brake(fw);
    }
    fw->cmd_brake_raw = brake_raw;
    fw->cmd_drive_raw = drive_raw;
    apply_outputs(fw);
}

void abs_rig_fw_on_frame(abs_rig_fw *fw, uint32_t id, const uint8_t *data, size_t length, uint32_t t_us,
                         uint32_t wheel_count, uint32_t road_count, abs_rig_fw_output *out)
{
    if (!fw || !out) {
        return;
    }
    begin(out);
    if (id != ABS_RIG_BRAKE_COMMAND_FRAME_ID) {
        fw->other_frames++;
        finish(fw, out);
        return;
    }
    if (!fw->new_session && t_us - fw->last_accept_us > SESSION_GAP_US) {
        fw->new_session = true;
        abs_rig_e2e_checker_init(&fw->e2e, ABS_RIG_BRAKE_COMMAND_E2E_MAX_DELTA_COUNTER);
    }
    if (!data || length != ABS_RIG_BRAKE_COMMAND_LENGTH) {
        fw->rx_wrong_length++;
        bad_frame(fw);
        finish(fw, out);
        return;
    }
    struct abs_rig_brake_command_t cmd;
    (void)abs_rig_brake_command_unpack(&cmd, data, length);  /* 8 bytes: it cannot fail */
    bool crc_ok = abs_rig_e2e_crc_ok(ABS_RIG_BRAKE_COMMAND_E2E_DATA_ID, data, length);
    if (crc_ok) {
        if (cmd.request >= REQUESTS) {
            fw->rx_undefined_value++;
            bad_frame(fw);
            finish(fw, out);
            return;
        }
        if (!(fw->new_session || !fw->has_last_cycle || abs_rig_cycle_is_newer(cmd.cycle_counter, fw->last_cycle))) {
            fw->rx_stale++;
            finish(fw, out);
            return;
        }
    }
    abs_rig_e2e_status status = abs_rig_e2e_check(&fw->e2e, cmd.counter, crc_ok, crc_ok);
    fw->rx_status[status]++;
    if (!crc_ok) {  /* WRONG_CRC */
        bad_frame(fw);
    }
    if (status != ABS_RIG_E2E_OK && status != ABS_RIG_E2E_OK_SOME_LOST) {
        finish(fw, out);
        return;
    }
    fw->new_session = false;
    fw->last_accept_us = t_us;
    struct abs_rig_wheel_encoders_t reply = {
        .counter = next_counter(fw, TX_ENCODERS),
        .cycle_echo = cmd.cycle_counter,
        .wheel_count = (uint16_t)(wheel_count & COUNT_MASK),
        .road_count = (uint16_t)(road_count & COUNT_MASK),
        .sample_time = (uint16_t)t_us,  /* the pack keeps its low 12 bits: t_us mod 4096 */
    };
    abs_rig_fw_frame *frame = add_frame(out, ABS_RIG_WHEEL_ENCODERS_FRAME_ID);
    (void)abs_rig_wheel_encoders_pack(frame->data, &reply, sizeof frame->data);
    abs_rig_e2e_protect(ABS_RIG_WHEEL_ENCODERS_E2E_DATA_ID, frame->data, sizeof frame->data);
    fw->replies++;
    command(fw, cmd.request, cmd.brake_duty, cmd.drive_duty, t_us);
    fw->has_last_cycle = true;
    fw->last_cycle = cmd.cycle_counter;
    finish(fw, out);
}

static void send_status(abs_rig_fw *fw, abs_rig_fw_output *out)
{
    struct abs_rig_rig_status_t status = {
        .counter = next_counter(fw, TX_STATUS),
        .state = fw->state,
        .fault_watchdog = fw->fault_watchdog,
        .fault_overspeed = fw->fault_overspeed,
        .fault_bad_frames = fw->bad_since_status,
        .fault_supply = 0,
        .bad_frames = fw->bad_frames,
        .applied_brake_duty = fw->brake_pwm,
        .applied_drive_duty = (uint8_t)((fw->drive_pwm * DRIVE_REPORT_LEVELS + ABS_RIG_FW_PWM_LEVELS / 2u)
                                        / ABS_RIG_FW_PWM_LEVELS),
        .firmware_time = (uint16_t)(fw->ticks % FIRMWARE_TIME_MODULO_MS),
    };
    fw->bad_since_status = false;
    abs_rig_fw_frame *frame = add_frame(out, ABS_RIG_RIG_STATUS_FRAME_ID);
    (void)abs_rig_rig_status_pack(frame->data, &status, sizeof frame->data);
    abs_rig_e2e_protect(ABS_RIG_RIG_STATUS_E2E_DATA_ID, frame->data, sizeof frame->data);
}

static void send_timing(abs_rig_fw *fw, abs_rig_fw_output *out)
{
    struct abs_rig_rig_timing_t timing = {
        .counter = next_counter(fw, TX_TIMING),
        .reply_delay_last = (uint16_t)(fw->reply_delay_last_us < REPLY_DELAY_MAX_US ? fw->reply_delay_last_us
                                                                                     : REPLY_DELAY_MAX_US),
        .reply_delay_max = (uint16_t)(fw->reply_delay_max_us < REPLY_DELAY_MAX_US ? fw->reply_delay_max_us
                                                                                   : REPLY_DELAY_MAX_US),
        .replies = (uint16_t)(fw->replies % REPLIES_MODULO),
        .firmware_time = (uint16_t)(fw->ticks % FIRMWARE_TIME_MODULO_MS),
    };
    fw->reply_delay_max_us = 0;
    abs_rig_fw_frame *frame = add_frame(out, ABS_RIG_RIG_TIMING_FRAME_ID);
    (void)abs_rig_rig_timing_pack(frame->data, &timing, sizeof frame->data);
    abs_rig_e2e_protect(ABS_RIG_RIG_TIMING_E2E_DATA_ID, frame->data, sizeof frame->data);
}

static void send_thresholds(abs_rig_fw *fw, abs_rig_fw_output *out)
{
    struct abs_rig_rig_thresholds_t thresholds = {
        .counter = next_counter(fw, TX_THRESHOLDS),
        .sequence = (uint16_t)((fw->ticks / THRESHOLDS_EVERY_TICKS - 1u) % SEQUENCE_MODULO),
        .spin_up_speed = fw->limits.spin_up_raw,
        .min_speed = fw->limits.min_speed_raw,
        .overspeed_limit = fw->limits.overspeed_raw,
        .brake_duty_clamp = fw->limits.brake_clamp_raw,
    };
    abs_rig_fw_frame *frame = add_frame(out, ABS_RIG_RIG_THRESHOLDS_FRAME_ID);
    (void)abs_rig_rig_thresholds_pack(frame->data, &thresholds, sizeof frame->data);
    abs_rig_e2e_protect(ABS_RIG_RIG_THRESHOLDS_E2E_DATA_ID, frame->data, sizeof frame->data);
}

void abs_rig_fw_tick(abs_rig_fw *fw, uint32_t t_us, uint32_t wheel_count, uint32_t road_count,
                     abs_rig_fw_output *out)
{
    (void)wheel_count;  /* the firmware decides on the road wheel alone */
    if (!fw || !out) {
        return;
    }
    begin(out);
    uint32_t ticks = ++fw->ticks;
    if (!fw->window_filled) {
        for (uint32_t i = 0; i < ABS_RIG_FW_SPEED_WINDOW_TICKS; i++) {
            fw->road_window[i] = road_count;
        }
        fw->window_filled = true;
    }
    uint32_t slot = ticks % ABS_RIG_FW_SPEED_WINDOW_TICKS;
    int32_t speed = delta32(road_count, fw->road_window[slot]);
    fw->road_speed_counts = speed;
    fw->road_window[slot] = road_count;
    bool standing = standstill_update(fw, road_count);
    const abs_rig_fw_limits *lim = &fw->limits;
    if (speed > lim->overspeed_counts && !fw->fault_overspeed) {
        fw->fault_overspeed = true;
        enter_safe(fw);
    } else if (fw->fault_overspeed && standing) {
        fw->fault_overspeed = false;  /* latched until the road wheel stops */
    }
    if (active(fw->state) && fw->has_command && t_us - fw->last_command_us > WATCHDOG_US) {
        fw->fault_watchdog = true;
        enter_safe(fw);
    }
    if (fw->state == ST_SPIN_UP && speed >= lim->spin_up_counts) {
        fw->state = ST_BRAKING;
        apply_outputs(fw);
    }
    if (fw->state == ST_BRAKING && speed < lim->min_speed_counts) {
        enter_full_brake(fw);
    } else if (fw->state == ST_FULL_BRAKE && standing) {
        fw->state = ST_STOPPED;
        apply_outputs(fw);
    }
    if (ticks % STATUS_EVERY_TICKS == 0u) {
        send_status(fw, out);
        send_timing(fw, out);
    }
    if (ticks % THRESHOLDS_EVERY_TICKS == 0u) {
        send_thresholds(fw, out);
    }
    finish(fw, out);
}

void abs_rig_fw_note_reply_delay(abs_rig_fw *fw, uint32_t delay_us)
{
    if (fw == NULL) {
        return;
    }
    fw->reply_delay_last_us = delay_us;
    if (delay_us > fw->reply_delay_max_us) {
        fw->reply_delay_max_us = delay_us;
    }
}

size_t abs_rig_fw_size(void)
{
    return sizeof(abs_rig_fw);
}

size_t abs_rig_fw_snapshot(const abs_rig_fw *fw, uint32_t *values, size_t n)
{
    if (fw == NULL) {
        return 0;
    }
    const uint32_t all[] = {
        fw->state, fw->fault_watchdog, fw->fault_overspeed, fw->bad_frames, fw->bad_since_status, fw->brake_pwm,
        fw->drive_pwm, fw->cmd_brake_raw, fw->cmd_drive_raw, fw->ticks, (uint32_t)fw->road_speed_counts,
        fw->standstill_held, fw->has_last_cycle, fw->last_cycle, fw->new_session, fw->last_accept_us,
        fw->last_command_us, fw->replies, fw->reply_delay_last_us, fw->reply_delay_max_us, fw->other_frames,
        fw->rx_status[ABS_RIG_E2E_OK], fw->rx_status[ABS_RIG_E2E_OK_SOME_LOST], fw->rx_status[ABS_RIG_E2E_REPEATED],
        fw->rx_status[ABS_RIG_E2E_WRONG_SEQUENCE], fw->rx_status[ABS_RIG_E2E_WRONG_CRC], fw->rx_wrong_length,
        fw->rx_undefined_value, fw->rx_stale,
    };
    size_t count = sizeof all / sizeof all[0];
    for (size_t i = 0; i < count && i < n && values != NULL; i++) {
        values[i] = all[i];
    }
    return count;
}
