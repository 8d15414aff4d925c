# abs-hil run: the paper's rig experiment (§3.2) against rig-sim on the host-local bus.
# These are the built-in defaults: `abs-hil run` with no --config runs exactly this.
bus:
  interface: udp_multicast   # host-local; frames never leave the machine (hop_limit 0)
  channel: 239.74.163.2
  port: 43113

emulator:
  start: true                # start rig-sim as a child process; it writes truth.csv
  clock: realtime            # or lockstep: deterministic, the loop does not wait
  fifo_priority: 1           # realtime: the emulator at the lowest SCHED_FIFO priority, best effort (0: normal)

realtime:                    # each item best effort; what cannot be set is reported
  sched_fifo_priority: 50    # without root, CAP_SYS_NICE or an rtprio limit: NOT set (0: normal)
  cpu: null
  mlockall: false
  freeze_gc: true
  timer_slack_ns: 1000
  cpu_dma_latency_us: 0      # PM QoS while the run lasts, as cyclictest does (null: untouched)
  slice_us: 100              # EEVDF slice request at normal priority (Linux >= 6.12; null: untouched)
  require: false             # true: refuse to run without what was asked

experiment:
  spin_up_speed_kmh: 70.0    # must equal the firmware's threshold (checked against RigThresholds)
  min_speed_kmh: 10.8        # 3 m/s: below it full brake, no ABS
  overspeed_kmh: 85.0        # the controller's own trip, below the rig's 2344 rpm (87 km/h)
  drive_duty: 1.0
  slip_ref: 0.10             # reference at brake start ...
  slip_ref_stepped: 0.1875   # ... stepped up to the rig curve's peak (wet -> dry, the paper's §3.2)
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
    dead_zone_duty: 0.4074803149606299  # = 6.21 / 15.24, the maker's model the emulator runs
    duty_clamp: 1.0
  nffc:
    widths_error: [0.03, 0.03, 0.03]
    learning:
      law: printed
      weight_rate: 200.0
      delta: 6.0

safety:
  require_arm: false
  max_missed_replies: 40     # consecutive cycles without a usable reply -> fault (below the 50 ms watchdog)
  max_overruns: 25
  status_timeout_s: 0.1
  min_reply_share: 0.2       # usable replies in the last 500 cycles at least this share, else fault
