"""The identification experiments both sides name: `abs-hil identify` runs them, `rig-sim
fit` reads their run folders (docs/model.md, "Identifying your rig").

A run folder's config.yaml says which experiment it is (`experiment.program`); the
programs themselves (the duties and when) are abs_hil/safety/programs.py's.
"""

from __future__ import annotations

# In the order `abs-hil identify` runs them; "abs" is the ordinary ABS experiment.
EXPERIMENTS = ("coast_down", "spin_up", "brake_steps", "brake_prbs", "brake_ramps", "validation")
HELD_OUT = "validation"  # not fitted: the fit's figure is computed on it
PROGRAM_KEY = ("experiment", "program")  # where a run folder's config.yaml names it
