"""A run folder's files: the one home of their names, for both sides (abs-hil writes most of
them; rig-sim, as the run's emulator, writes the truth and its own account). What each file
holds is in docs/usage.md ("A run's folder")."""

RUN_CONFIG = "config.yaml"       # the run's effective config: what replay and summarize rebuild from
RUN_RECORD = "run.json"          # what only the loop knew at the end of the run
SUMMARY = "summary.json"         # the run's result, quality, timing and verdict, from the folder alone
TRACE_CSV = "trace.csv"          # the controller's trace, its header the row type's fields
TRUTH_CSV = "truth.csv"          # the emulator's truth, one row per tick (absent for a real rig)
CAN_LOG = "can.log"              # every frame on the bus, in candump format
TELEMETRY_JSON = "telemetry.json"  # the logger's counts, written last
EMULATOR_JSON = "emulator.json"  # the emulator's own account of the run
EMULATOR_LOG = "emulator.log"    # the emulator's diagnostics
RUN_RRD = "run.rrd"              # the run's Rerun recording
TRUTH_RRD = "truth.rrd"          # the emulator's recording, merged into run.rrd at the end (left if that failed)
