# The rig experiment in lockstep (in-process, deterministic), NFFC+PD against PD alone, with
# and without seeded encoder glitches. (Not frame loss: in lockstep every lost command
# waits out the 0.5 s reply timeout.)
name: experiment-glitches
kind: experiment
grid:
  hil.controller.mode: [nffc+pd, pd]
  emulator.faults.glitch: [0.0, 0.02]
  emulator.faults.seed: [1]
