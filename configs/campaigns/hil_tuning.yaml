# How the HIL default controller (configs/hil.yaml, docs/model.md "The controller on the
# rig") was tuned: the lockstep experiment in-process, swept around the chosen point.
# A first, wider sweep (144 runs) had set: lag compensation on, de/dt from the estimator,
# error MF widths 0.03, kP 60; it also compared delta 1/2/4, weight rate 100-400, kD 0.5/1.
# This one (81 runs, about 80 s on 2 cores) adds the slip-velocity error and picks
# closed_lag_s 0.024, delta 6, weight rate 200, kD 0.4.
name: hil-tuning
kind: experiment
grid:
  hil.controller.error_rate_from: [estimator]
  hil.controller.error_speed_scale_mps: [19.444]
  hil.controller.nffc.widths_error: [[0.03, 0.03, 0.03]]
  hil.controller.lag_compensation.actuator_lag_s: [0.048]
  hil.controller.lag_compensation.closed_lag_s: [0.016, 0.024, 0.032]
  hil.controller.nffc.learning.delta: [3.0, 4.0, 6.0]
  hil.controller.nffc.learning.weight_rate: [150, 200, 300]
  hil.controller.kd_nms: [0.4, 0.5, 0.7]
