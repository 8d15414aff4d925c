# How configs/rig_sim.yaml's controller was tuned: the SIL at rig fidelity on the paper's
# three roads. Earlier sweeps (108, 432 and 144 runs) set kP 60, the lag compensation and a
# smoother estimator; this last one (243 runs, about 35 s on 2 cores) found 14 settings
# within 1.5 x the HIL's bounds everywhere, and the one picked has the widest margins:
# closed_lag_s 0.016, delta 2, weight rate 100, kD 1.25, jerk noise 6e4.
name: rig-sim-tuning
kind: sil
base: ../rig_sim.yaml
grid:
  controller.lag_compensation.closed_lag_s: [0.012, 0.016, 0.020]
  controller.nffc.learning.delta: [1.5, 2.0, 3.0]
  controller.nffc.learning.weight_rate: [75, 100, 130]
  controller.kd_nms: [1.25, 1.5, 1.75]
  estimator.jerk_noise: [10000.0, 30000.0, 60000.0]
