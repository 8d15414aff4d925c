# How configs/rig_sim.yaml's controller was tuned: the SIL at rig fidelity on the paper's
# three roads (108 runs, about 15 s on 2 cores); picked: closed_lag_s 0.024, delta 4,
# weight rate 100, kD 1.0, kP 60.
name: rig-sim-tuning
kind: sil
base: ../rig_sim.yaml
grid:
  controller.lag_compensation.closed_lag_s: [0.016, 0.024]
  controller.nffc.learning.delta: [4.0, 6.0]
  controller.nffc.learning.weight_rate: [50, 100, 200]
  controller.kd_nms: [0.4, 0.7, 1.0]
  controller.kp_nm: [60, 120, 200]
