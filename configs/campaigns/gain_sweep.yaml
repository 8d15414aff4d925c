# kP x kD x the NFFC's weight rate on the SIL at rig fidelity (27 runs): the first tuning of
# the rig-fidelity gains; the present ones come from rig_sim_tuning.yaml. `abs-hil campaign configs/campaigns/gain_sweep.yaml`, then read
# results.csv (slip_rms_mean, pd_share_mean) or report.png.
name: gain-sweep
kind: sil
base: ../rig_sim.yaml
grid:
  controller.kp_nm: [30.0, 60.0, 120.0]
  controller.kd_nms: [0.5, 1.0, 2.0]
  controller.nffc.learning.weight_rate: [5.0, 20.0, 60.0]
