"""The exit codes of `rig-sim` (every subcommand, `rig-sim fit` included; `rig-sim --help` lists them)."""

EXIT_OK = 0        # a clean stop; a fit written
EXIT_FAILURE = 1   # a runtime failure (the bus, a file); a fit that did not converge or is refused
EXIT_USAGE = 2     # bad config or arguments: one line, nothing started or written
