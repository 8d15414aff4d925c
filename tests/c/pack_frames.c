/* Test driver: packs frames with the generated cantools code and the E2E CRC, as the
 * rig firmware would. stdin: one frame per line, "<Name> <Counter> <signal values in DBC
 * order after Counter>"; stdout: the 8 bytes in hex. */
#include <stdio.h>
#include <string.h>

#include "abs_rig.h"
#include "abs_rig_e2e.h"

static void print_frame(const uint8_t *frame)
{
    for (int i = 0; i < 8; i++) {
        printf("%02x", frame[i]);
    }
    printf("\n");
}

int main(void)
{
    char line[512];
    char name[64];
    uint8_t frame[8];

    while (fgets(line, sizeof line, stdin) != NULL) {
        unsigned counter;
        int used = 0;
        if (sscanf(line, "%63s %u %n", name, &counter, &used) < 2) {
            return 2;
        }
        const char *rest = line + used;
        memset(frame, 0, sizeof frame);
        if (strcmp(name, "BrakeCommand") == 0) {
            struct abs_rig_brake_command_t m;
            unsigned request, cycle;
            double brake, drive;
            abs_rig_brake_command_init(&m);
            if (sscanf(rest, "%u %u %lf %lf", &request, &cycle, &brake, &drive) != 4) return 2;
            m.counter = (uint8_t)counter;
            m.request = (uint8_t)request;
            m.cycle_counter = (uint16_t)cycle;
            m.brake_duty = abs_rig_brake_command_brake_duty_encode(brake);
            m.drive_duty = abs_rig_brake_command_drive_duty_encode(drive);
            abs_rig_brake_command_pack(frame, &m, sizeof frame);
            abs_rig_e2e_protect(ABS_RIG_BRAKE_COMMAND_E2E_DATA_ID, frame, sizeof frame);
        } else if (strcmp(name, "WheelEncoders") == 0) {
            struct abs_rig_wheel_encoders_t m;
            unsigned echo, wheel, road, sample;
            abs_rig_wheel_encoders_init(&m);
            if (sscanf(rest, "%u %u %u %u", &echo, &wheel, &road, &sample) != 4) return 2;
            m.counter = (uint8_t)counter;
            m.cycle_echo = (uint16_t)echo;
            m.wheel_count = (uint16_t)wheel;
            m.road_count = (uint16_t)road;
            m.sample_time = (uint16_t)sample;
            abs_rig_wheel_encoders_pack(frame, &m, sizeof frame);
            abs_rig_e2e_protect(ABS_RIG_WHEEL_ENCODERS_E2E_DATA_ID, frame, sizeof frame);
        } else if (strcmp(name, "RigStatus") == 0) {
            struct abs_rig_rig_status_t m;
            unsigned state, wd, ov, bad, sup, nbad, time_ms;
            double brake, drive;
            abs_rig_rig_status_init(&m);
            if (sscanf(rest, "%u %u %u %u %u %u %lf %lf %u", &state, &wd, &ov, &bad, &sup, &nbad,
                       &brake, &drive, &time_ms) != 9) return 2;
            m.counter = (uint8_t)counter;
            m.state = (uint8_t)state;
            m.fault_watchdog = (uint8_t)wd;
            m.fault_overspeed = (uint8_t)ov;
            m.fault_bad_frames = (uint8_t)bad;
            m.fault_supply = (uint8_t)sup;
            m.bad_frames = (uint8_t)nbad;
            m.applied_brake_duty = abs_rig_rig_status_applied_brake_duty_encode(brake);
            m.applied_drive_duty = abs_rig_rig_status_applied_drive_duty_encode(drive);
            m.firmware_time = (uint16_t)time_ms;
            abs_rig_rig_status_pack(frame, &m, sizeof frame);
            abs_rig_e2e_protect(ABS_RIG_RIG_STATUS_E2E_DATA_ID, frame, sizeof frame);
        } else if (strcmp(name, "RigTiming") == 0) {
            struct abs_rig_rig_timing_t m;
            unsigned last, max, replies, time_ms;
            abs_rig_rig_timing_init(&m);
            if (sscanf(rest, "%u %u %u %u", &last, &max, &replies, &time_ms) != 4) return 2;
            m.counter = (uint8_t)counter;
            m.reply_delay_last = (uint16_t)last;
            m.reply_delay_max = (uint16_t)max;
            m.replies = (uint16_t)replies;
            m.firmware_time = (uint16_t)time_ms;
            abs_rig_rig_timing_pack(frame, &m, sizeof frame);
            abs_rig_e2e_protect(ABS_RIG_RIG_TIMING_E2E_DATA_ID, frame, sizeof frame);
        } else if (strcmp(name, "RigThresholds") == 0) {
            struct abs_rig_rig_thresholds_t m;
            unsigned sequence;
            double spin, min, over, clamp;
            abs_rig_rig_thresholds_init(&m);
            if (sscanf(rest, "%u %lf %lf %lf %lf", &sequence, &spin, &min, &over, &clamp) != 5) return 2;
            m.counter = (uint8_t)counter;
            m.sequence = (uint16_t)sequence;
            m.spin_up_speed = abs_rig_rig_thresholds_spin_up_speed_encode(spin);
            m.min_speed = abs_rig_rig_thresholds_min_speed_encode(min);
            m.overspeed_limit = abs_rig_rig_thresholds_overspeed_limit_encode(over);
            m.brake_duty_clamp = abs_rig_rig_thresholds_brake_duty_clamp_encode(clamp);
            abs_rig_rig_thresholds_pack(frame, &m, sizeof frame);
            abs_rig_e2e_protect(ABS_RIG_RIG_THRESHOLDS_E2E_DATA_ID, frame, sizeof frame);
        } else {
            return 2;
        }
        print_frame(frame);
    }
    return 0;
}
