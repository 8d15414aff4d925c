# SIL at rig fidelity of the paper's simulation (§3.1): 20 m/s straight-line braking,
# rough ice -> compact snow -> dry asphalt, 1 ms sample time, then braking on to a stop.
# fidelity 'rig': brake actuator (dead zone, 12-bit PWM, lag c31), 4096-count encoders with the
# speed estimator, one cycle of transport delay between sample and brake.
fidelity: rig
period_s: 0.001

plant:
  params: manual          # paper Table 2 with Mg = 19.62 N m
  # RK4 sub-steps per 1 ms period. One is enough: against 10, every figure of both SIL
  # configs agrees to 8 digits, at a fifth of the CPU (tests/test_sil.py checks it).
  substeps: 1
  duty_clamp: 1.0         # the simulation's clamp (the real rig's driver: 0.7)
  quantise_duty: true     # 12-bit PWM
  dead_time_ms: 0

scenario:
  initial_speed_mps: 20.0
  duration_s: 0.75
  roads:
    - {road: rough_ice, until_s: 0.25}
    - {road: compact_snow, until_s: 0.5}
    - {road: dry_asphalt}
  run_to_standstill: true
  abs_min_speed_mps: 3.0

controller:
  mode: nffc+pd
  # The actuator's 48 ms lag and the transport delay: the lag compensated, de/dt from the
  # speed estimator, a slip-velocity error, wider error MFs and boundary layer (33);
  # swept with abs-hil campaign (configs/campaigns/rig_sim_tuning.yaml, docs/model.md).
  kp_nm: 60.0
  kd_nms: 1.25
  derivative_filter_s: 0.002
  error_rate_from: estimator
  error_speed_scale_mps: 20.0      # e scaled by road speed / the initial 20 m/s
  lag_compensation:
    actuator_lag_s: 0.049          # 1 / c31 of the manual's parameters
    closed_lag_s: 0.016
  nffc:
    widths_error: [0.03, 0.03, 0.03]
    learning:
      law: printed        # eqs. (22)-(26) as printed; 'variant' for the published variant
      weight_rate: 100.0
      delta: 2.0

# A smoother speed estimate than the HIL's default (jerk noise 1e6): the roads here change
# every 0.25 s, and the slip noise through kD de/dt mattered more than the tracker's lag.
estimator:
  jerk_noise: 60000.0

# Peak-friction slip of each simulated road by road speed [m/s] (the pseudo-static
# curve); `rig-sim roads` prints these from the curves, a test keeps them in step.
reference_slip:
  rough_ice: [[0, 0.1], [2.5, 0.0995], [5, 0.099], [7.5, 0.0985], [10, 0.098], [12.5, 0.0975], [15, 0.0971], [17.5, 0.0966], [20, 0.0962], [22.5, 0.0957], [25, 0.0953], [30, 0.0945]]
  compact_snow: [[0, 0.2], [2.5, 0.1981], [5, 0.1962], [7.5, 0.1945], [10, 0.1928], [12.5, 0.1911], [15, 0.1895], [17.5, 0.188], [20, 0.1865], [22.5, 0.1851], [25, 0.1837], [30, 0.181]]
  dry_asphalt: [[0, 0.2999], [2.5, 0.2972], [5, 0.2946], [7.5, 0.292], [10, 0.2895], [12.5, 0.2871], [15, 0.2848], [17.5, 0.2825], [20, 0.2803], [22.5, 0.2781], [25, 0.276], [30, 0.272]]
