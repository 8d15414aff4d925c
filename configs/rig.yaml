# abs-hil run against the REAL rig on SocketCAN can0. No emulator is started and nothing
# is sent before --arm. The real rig's limits apply: brake duty clamp 0.7 (the driver's
# current limit) and the overspeed trip; the controller enforces both as well.
bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000

emulator:
  start: false

realtime:
  sched_fifo_priority: 50
  mlockall: true
  freeze_gc: true
  timer_slack_ns: 1000
  cpu_dma_latency_us: 0      # PM QoS while the run lasts, as cyclictest does (null: untouched)
  slice_us: 100              # EEVDF slice request at normal priority (Linux >= 6.12; null: untouched)
  require: false

experiment:
  spin_up_speed_kmh: 70.0
  min_speed_kmh: 10.8
  overspeed_kmh: 80.0        # below the rig's own 2344 rpm (87 km/h) trip
  slip_ref: 0.10
  slip_ref_stepped: 0.1875
  step_after_s: 0.6
  max_duration_s: 60.0

controller:                  # the rig's tuning (docs/model.md; configs/campaigns/hil_tuning.yaml)
  mode: nffc+pd
  kp_nm: 60.0
  kd_nms: 0.4
  error_rate_from: estimator          # de/dt from the speed estimator's accelerations
  error_speed_scale_mps: 19.444       # slip-velocity error: e scaled by road speed / 70 km/h
  lag_compensation:
    actuator_lag_s: 0.048             # the brake's lag c31 ...
    closed_lag_s: 0.024               # ... made to look half as long
  brake:
    dead_zone_duty: 0.415    # the manual's value for the real brake
    duty_clamp: 0.7          # the real rig's driver limit
  nffc:
    widths_error: [0.03, 0.03, 0.03]
    learning:
      law: printed
      weight_rate: 200.0
      delta: 6.0

safety:
  require_arm: true
