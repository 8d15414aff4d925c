/* rig_sim/fit.py simulate in C: see replay.h. Each function names the Python it mirrors;
 * the expressions keep the Python's order of operations (no contraction: -ffp-contract=off),
 * and Python's min and max are written out as they behave (the first argument unless the
 * second is strictly beyond it). */
#include "replay.h"

#include <math.h>

#include "abs_rig.h"

enum {
    REQ_SPIN_UP = ABS_RIG_BRAKE_COMMAND_REQUEST_SPIN_UP_CHOICE,
    REQ_FULL_BRAKE = ABS_RIG_BRAKE_COMMAND_REQUEST_FULL_BRAKE_CHOICE,
    REQ_RELEASE = ABS_RIG_BRAKE_COMMAND_REQUEST_RELEASE_CHOICE,
    REQ_RESET = ABS_RIG_BRAKE_COMMAND_REQUEST_RESET_CHOICE,
    ST_IDLE = ABS_RIG_RIG_STATUS_STATE_IDLE_CHOICE,
    ST_SPIN_UP = ABS_RIG_RIG_STATUS_STATE_SPIN_UP_CHOICE,
    ST_BRAKING = ABS_RIG_RIG_STATUS_STATE_BRAKING_CHOICE,
    ST_FULL_BRAKE = ABS_RIG_RIG_STATUS_STATE_FULL_BRAKE_CHOICE,
    ST_STOPPED = ABS_RIG_RIG_STATUS_STATE_STOPPED_CHOICE,
    ST_SAFE = ABS_RIG_RIG_STATUS_STATE_SAFE_CHOICE
};

static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

static int active(int32_t state) { return state == ST_SPIN_UP || state == ST_BRAKING || state == ST_FULL_BRAKE; }

void rig_replay_init(rig_replay_state *s)
{
    *s = (rig_replay_state){0};
    s->state = ST_IDLE;
}

/* friction.RigCurve.mu */
static double curve_mu(const rig_replay_plant *p, double slip)
{
    double lp = pow(slip, p->p);
    return p->c4 * lp / (p->a + lp) + ((p->c3 * slip + p->c2) * slip + p->c1) * slip;
}

/* drive.DriveMotor.torque_nm, for duty > 0 */
static double drive_torque_nm(const rig_replay_plant *p, double duty, double road_omega_radps)
{
    return py_max(p->stall_torque_nm * (py_min(duty, 1.0) - road_omega_radps / p->no_load_speed_radps), 0.0);
}

/* physics.rig_derivatives' f */
static void derivatives(const rig_replay_plant *p, double x1, double x2, double m1, double brake_target_nm,
                        double drive_duty, double out[3])
{
    double v1 = p->r1 * x1, v2 = p->r2 * x2, s, slip;
    if (v2 >= v1) {
        s = 1.0;
        slip = (v2 - v1) / (v2 > p->min_speed_mps ? v2 : p->min_speed_mps);
    } else {
        s = -1.0;
        slip = (v1 - v2) / (v1 > p->min_speed_mps ? v1 : p->min_speed_mps);
    }
    double norm = sqrt(v1 * v1 + v2 * v2) * p->inv_fade;
    double fade = norm < 1.0 ? (3.0 - 2.0 * norm) * norm * norm : 1.0;
    double smu = s * curve_mu(p, slip * fade) * fade;
    double s1 = tanh(x1 * p->inv_eps);
    double fn = (p->mg + s1 * (m1 + p->m10) + p->d1 * x1) / (p->lever * (p->sin_phi - smu * p->cos_phi));
    double tyre = fn * smu;
    out[0] = (tyre * p->r1 - p->d1 * x1 - s1 * (p->m10 + m1)) * p->inv_j1;
    double drive_nm = drive_duty > 0.0 ? drive_torque_nm(p, drive_duty, x2) : 0.0;
    out[1] = (drive_nm - tyre * p->r2 - p->d2 * x2 - tanh(x2 * p->inv_eps) * p->m20) * p->inv_j2;
    out[2] = p->lag * (brake_target_nm - m1);
}

/* physics.RigPhysics.step, one substep */
static void physics_step(const rig_replay_plant *p, rig_replay_state *s, double h, double u, double d)
{
    double x1 = s->wheel_omega_radps, x2 = s->road_omega_radps, m1 = s->brake_torque_nm;
    double a1 = s->wheel_angle_rad, a2 = s->road_angle_rad;
    double hh = 0.5 * h, h6 = h / 6.0, k1[3], k2[3], k3[3], k4[3];
    derivatives(p, x1, x2, m1, u, d, k1);
    double y1 = x1 + hh * k1[0], y2 = x2 + hh * k1[1];
    derivatives(p, y1, y2, m1 + hh * k1[2], u, d, k2);
    double z1 = x1 + hh * k2[0], z2 = x2 + hh * k2[1];
    derivatives(p, z1, z2, m1 + hh * k2[2], u, d, k3);
    double w1 = x1 + h * k3[0], w2 = x2 + h * k3[1];
    derivatives(p, w1, w2, m1 + h * k3[2], u, d, k4);
    a1 += h6 * (x1 + 2.0 * (y1 + z1) + w1);
    a2 += h6 * (x2 + 2.0 * (y2 + z2) + w2);
    x1 += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]);
    x2 += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]);
    m1 += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]);
    if (x1 < 0.0) {
        x1 = 0.0;
    }
    if (x2 < 0.0) {
        x2 = 0.0;
    }
    s->wheel_omega_radps = x1;
    s->road_omega_radps = x2;
    s->brake_torque_nm = m1;
    s->wheel_angle_rad = a1;
    s->road_angle_rad = a2;
}

void rig_replay_physics_steps(const rig_replay_plant *p, rig_replay_state *s, int32_t substeps, double h,
                              double brake_target_nm, double drive_duty)
{
    for (int32_t i = 0; i < substeps; i++) {
        physics_step(p, s, h, brake_target_nm, drive_duty);
    }
}

/* actuator.BrakeActuator.command (no dead time), then params.RigParams.brake_torque_nm */
static double actuator_command(const rig_replay_plant *p, double duty)
{
    duty = py_min(py_max(duty, 0.0), p->duty_clamp);
    if (p->quantise) {
        duty = nearbyint(py_min(py_max(duty, 0.0), 1.0) * p->pwm_levels) / p->pwm_levels; /* round half to even */
    }
    if (duty < p->brake_dead_zone_duty) {
        return 0.0;
    }
    return py_max(p->brake_gain_nm * duty - p->brake_offset_nm, 0.0);
}

/* firmware.RigFirmware._outputs_off, _apply_outputs, _enter_full_brake, _enter_safe */
static void outputs_off(const rig_replay_plant *p, rig_replay_state *s)
{
    s->applied_drive_duty = 0.0;
    s->brake_target_nm = actuator_command(p, 0.0);
}

static void apply_outputs(const rig_replay_plant *p, rig_replay_state *s)
{
    if (s->state == ST_SPIN_UP) {
        s->applied_drive_duty = s->commanded_drive_duty;
        s->brake_target_nm = actuator_command(p, 0.0);
    } else if (s->state == ST_BRAKING) {
        s->applied_drive_duty = 0.0;
        s->brake_target_nm = actuator_command(p, s->commanded_brake_duty);
    } else if (s->state == ST_FULL_BRAKE) {
        s->applied_drive_duty = 0.0;
        s->brake_target_nm = actuator_command(p, p->duty_clamp);
    } else {
        outputs_off(p, s);
    }
}

static void enter_full_brake(const rig_replay_plant *p, rig_replay_state *s)
{
    s->state = ST_FULL_BRAKE;
    s->standstill_resting = 0;
    apply_outputs(p, s);
}

static void enter_safe(const rig_replay_plant *p, rig_replay_state *s)
{
    s->state = ST_SAFE;
    outputs_off(p, s);
}

/* firmware_protocol.contract.Standstill.update */
static int standstill_update(const rig_replay_plant *p, rig_replay_state *s, double t_s, double road_omega_radps)
{
    if (road_omega_radps < p->stopped_speed_radps) {
        if (!s->standstill_resting) {
            s->standstill_since_s = t_s;
            s->standstill_resting = 1;
        }
        return t_s - s->standstill_since_s >= p->stopped_hold_s;
    }
    s->standstill_resting = 0;
    return 0;
}

/* firmware.RigFirmware._check_limits (no road change) */
static void check_limits(const rig_replay_plant *p, rig_replay_state *s)
{
    double road = s->road_omega_radps;
    if (road > p->overspeed_radps && !s->fault_overspeed) {
        s->fault_overspeed = 1;
        enter_safe(p, s);
    }
    if (s->fault_overspeed && road < p->stopped_speed_radps) {
        s->fault_overspeed = 0;
    }
    if (active(s->state) && s->has_last_command && s->time_s - s->last_command_s > p->watchdog_timeout_s) {
        s->fault_watchdog = 1;
        enter_safe(p, s);
    }
    if (s->state == ST_SPIN_UP && road >= p->spin_up_radps) {
        s->state = ST_BRAKING;
        s->applied_drive_duty = 0.0;
    }
    if (s->state == ST_BRAKING && road < p->min_speed_radps) {
        enter_full_brake(p, s);
    }
    if (s->state == ST_FULL_BRAKE && standstill_update(p, s, s->time_s, road)) {
        s->state = ST_STOPPED;
        outputs_off(p, s);
    }
}

/* firmware.RigFirmware.advance_to */
static void advance_to(const rig_replay_plant *p, rig_replay_state *s, double t_s)
{
    double t0 = s->time_s, span = t_s - t0;
    if (span <= 1e-12) {
        return;
    }
    double steps_f = ceil(span / p->period_s - p->step_slack);
    int64_t steps = steps_f < 1.0 ? 1 : (int64_t)steps_f;
    double dt = span / (double)steps;
    for (int64_t k = 1; k <= steps; k++) {
        physics_step(p, s, dt, s->brake_target_nm, s->applied_drive_duty);
        s->time_s = k == steps ? t_s : t0 + (double)k * dt;
        check_limits(p, s);
    }
}

/* firmware.RigFirmware.on_command */
static void on_command(const rig_replay_plant *p, rig_replay_state *s, int32_t request, double brake_duty,
                       double drive_duty)
{
    s->last_command_s = s->time_s;
    s->has_last_command = 1;
    int32_t state = s->state;
    if (request == REQ_RESET) {
        if (state == ST_SAFE && s->fault_overspeed) {
            /* not until the road wheel has stopped */
        } else if (state == ST_SAFE || state == ST_STOPPED || active(state)) {
            s->state = ST_IDLE;
            s->fault_watchdog = 0;
            outputs_off(p, s);
        }
    } else if (request == REQ_RELEASE) {
        if (active(state)) {
            s->state = ST_IDLE;
            outputs_off(p, s);
        }
    } else if (request == REQ_SPIN_UP && state == ST_IDLE) {
        s->state = ST_SPIN_UP;
    } else if (request == REQ_FULL_BRAKE && state == ST_BRAKING) {
        enter_full_brake(p, s);
    }
    s->commanded_brake_duty = brake_duty;
    s->commanded_drive_duty = drive_duty;
    apply_outputs(p, s);
}

int64_t rig_replay(const rig_replay_plant *p, rig_replay_state *s, int64_t n_commands, const double *t_s,
                   const int32_t *request, const double *brake_duty, const double *drive_duty, int64_t n_wanted,
                   const int64_t *reply_index, const uint8_t *reset, const double *reset_wheel_radps,
                   const double *reset_road_radps, double *wheel_angle_rad, double *road_angle_rad)
{
    int64_t j = 0;
    if (n_wanted <= 0) {
        return 0;
    }
    for (int64_t i = 0; i < n_commands; i++) {
        advance_to(p, s, t_s[i]);
        if (i == reply_index[j]) {
            if (reset[j]) {
                s->wheel_omega_radps = reset_wheel_radps[j];
                s->road_omega_radps = reset_road_radps[j];
            }
            wheel_angle_rad[j] = s->wheel_angle_rad;
            road_angle_rad[j] = s->road_angle_rad;
            j++;
            if (j == n_wanted) {
                break;
            }
        }
        on_command(p, s, request[i], brake_duty[i], drive_duty[i]);
    }
    return j;
}
