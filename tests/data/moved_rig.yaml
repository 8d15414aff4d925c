# A rig the fit does not know (issue 28's recovery figure): every parameter that
# rig-sim fit fits moved by 10-30 % from the manual set (paper Table 2), the friction
# curve changed, the fixed ones (geometry, the road wheel's inertia, the normal load) as
# published. The dead zone sits above offset / gain, so that the brake map jumps there.
base: manual
rig:
  wheel_inertia_kgm2: 9.036e-3     # x 1.20
  wheel_viscous_nms: 1.4843e-4     # x 1.25
  road_viscous_nms: 1.7174e-4      # x 0.80
  wheel_static_nm: 0.00416         # x 1.30
  road_static_nm: 0.078625         # x 0.85
  brake_gain_nm: 12.954            # x 0.85
  brake_offset_nm: 5.4648          # x 0.88
  brake_dead_zone_duty: 0.4648     # x 1.12
  brake_lag_per_s: 16.296          # x 0.80
drive:
  stall_torque_nm: 2.55            # x 0.85
  no_load_speed_radps: 286.0       # x 1.10
surface:
  c1: -0.0508801                   # x 1.20
  c4: 0.357832                     # x 0.88
  a: 3.21562e-4                    # x 1.25
  p: 2.35139                       # x 1.12
