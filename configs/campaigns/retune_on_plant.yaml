# Re-tune the HIL controller on a plant of your own (a parameter file, what `rig-sim fit`
# is to write; rig_sim/plant.py): the lockstep experiment in-process, on the emulator
# with that plant, swept around the default tuning (configs/hil.yaml, hil_tuning.yaml).
# The controller's lag model follows the brake's lag, so it is swept with the gains.
#   abs-hil campaign configs/campaigns/retune_on_plant.yaml --set emulator.rig.params=my_rig.yaml
# Without --set it runs on the maker set: the default tuning's own plant. 27 runs, about
# 20 s on 2 cores (18.6 s here); each run must stop (expect), results.csv ranks them.
name: retune-on-plant
kind: experiment
expect: {result: STOPPED}
grid:
  hil.controller.kd_nms: [0.3, 0.4, 0.5]
  hil.controller.lag_compensation.actuator_lag_s: [0.040, 0.048, 0.056]
  hil.controller.lag_compensation.closed_lag_s: [0.016, 0.024, 0.032]
