/* A run's BrakeCommands replayed through the emulator's firmware and physics, for rig-sim fit
 * (rig_sim/fit.py simulate): the same arithmetic as rig_sim/firmware.py, rig_sim/actuator.py,
 * rig_sim/physics.py and the rig's own friction curve (rig_sim/friction.py RigCurve), in the
 * same order, so that the angles are the Python's to the last bit
 * (tests/test_replay_c.py). Only what a replay of an identification run reaches: no faults,
 * no road change, no brake dead time. Its physics step alone is exported too, for the
 * emulator's physics (rig_replay_physics_steps).
 *
 * C11, no heap, no global state: the plant is the caller's, bound once as the Python binds
 * it (every derived constant computed there), and the state is one struct the caller owns. */
#ifndef RIG_REPLAY_H
#define RIG_REPLAY_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    /* rig_sim.physics.rig_derivatives' bound constants */
    double r1, r2, inv_fade, inv_eps, mg, m10, m20, d1, d2, lever, sin_phi, cos_phi, inv_j1, inv_j2, lag;
    double min_speed_mps;                 /* physics._MIN_SPEED_MPS */
    /* friction.RigCurve */
    double c1, c2, c3, c4, a, p;
    /* drive.DriveMotor */
    double stall_torque_nm, no_load_speed_radps;
    /* params.RigParams.brake_torque_nm and actuator.BrakeActuator */
    double brake_gain_nm, brake_offset_nm, brake_dead_zone_duty, duty_clamp;
    int32_t quantise;                     /* 12-bit PWM */
    double pwm_levels;                    /* firmware_protocol.pwm.PWM_LEVELS */
    /* the firmware's thresholds (config.ThresholdConfig.road_omegas_radps) and the contract */
    double spin_up_radps, min_speed_radps, overspeed_radps;
    double period_s, step_slack, watchdog_timeout_s, stopped_speed_radps, stopped_hold_s;
} rig_replay_plant;

typedef struct {
    double wheel_omega_radps, road_omega_radps, brake_torque_nm, wheel_angle_rad, road_angle_rad;
    double time_s;
    double last_command_s;
    int32_t has_last_command;
    int32_t state;                        /* FirmwareState, the DBC's values (abs_rig.h) */
    int32_t fault_watchdog, fault_overspeed;
    double commanded_brake_duty, commanded_drive_duty, brake_target_nm, applied_drive_duty;
    double standstill_since_s;
    int32_t standstill_resting;           /* standstill_since_s is set */
} rig_replay_state;

/* The state a fresh RigFirmware starts in (IDLE, at rest, time 0). */
void rig_replay_init(rig_replay_state *s);

/* physics.RigPhysics.step (not direct_brake) on the rig's own curve: `substeps` RK4 steps of
 * h each with the brake target and drive duty held; only the plant's physics fields (the
 * derivatives' constants, the curve, the drive) and the state's five physical values are
 * used. The emulator's physics (rig_sim/hardware.py) runs on it. */
void rig_replay_physics_steps(const rig_replay_plant *p, rig_replay_state *s, int32_t substeps, double h,
                              double brake_target_nm, double drive_duty);

/* fit.simulate: the commands (t_s[i], request[i], brake_duty[i], drive_duty[i]) applied in
 * turn; at each answered one (reply_index, ascending, the first n_wanted of them) the
 * wheels' speeds are set to reset_wheel_radps[j], reset_road_radps[j] where reset[j] is
 * non-zero, and both shaft angles [rad] are written to wheel_angle_rad[j], road_angle_rad[j]
 * before the command is applied. Returns the replies written: n_wanted, or fewer if the
 * commands ran out. */
int64_t rig_replay(const rig_replay_plant *p, rig_replay_state *s, int64_t n_commands, const double *t_s,
                   const int32_t *request, const double *brake_duty, const double *drive_duty, int64_t n_wanted,
                   const int64_t *reply_index, const uint8_t *reset, const double *reset_wheel_radps,
                   const double *reset_road_radps, double *wheel_angle_rad, double *road_angle_rad);

#ifdef __cplusplus
}
#endif

#endif
