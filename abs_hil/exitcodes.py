"""The exit codes of `abs-hil` (every command; `abs-hil run --help` lists them)."""

EXIT_OK = 0             # run: STOPPED; bench: every run did; replay: every command matched; simulate: done
EXIT_FAULT = 1          # a fault ended the run, the safe command was sent (bench: a run did not stop)
EXIT_USAGE = 2          # bad config, arguments or run folder: nothing was sent
EXIT_INTERRUPTED = 3    # SIGINT, SIGTERM or SIGHUP, in any phase: the safe command was sent
EXIT_UNAVAILABLE = 4    # the bus, the emulator, the logger or the real-time setup could not be had
EXIT_EXPECTATIONS = 5   # the run ended as it should, but its `expect:` block failed (a fault stays 1)
