# rig-sim: the emulator of the rig firmware, on the host-local bus.
bus:
  interface: udp_multicast   # host-local; frames never leave the machine (hop_limit 0)
  channel: 239.74.163.2
  port: 43113
clock: realtime              # or lockstep: one physics period per BrakeCommand, reproducible
firmware: c                  # the firmware core a rig runs (firmware/core/), or python: its twin

rig:
  params: maker              # the maker's simulation model; 'manual' for the paper's Table 2
  road: rig                  # the rig's own surface, paper eq. (6)
  duty_clamp: 1.0            # brake driver clamp: 1.0 as the maker's simulation, 0.7 the real rig
  dead_time_ms: 0

thresholds:
  spin_up_speed_kmh: 70.0    # the paper's velocity threshold (196.4 rad/s road wheel)
  min_speed_kmh: 10.8        # 3 m/s: below it the firmware applies maximum brake
  overspeed_rpm: 2344        # the real rig's hardware trip

faults:                      # all off; see rig-sim --help for the command-line equivalents
  seed: 0
  drop_rx: 0.0
  drop_tx: 0.0
  timeline: []               # e.g. [{at_s: 2.0, kind: drop, for_s: 0.03}]
