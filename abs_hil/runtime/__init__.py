"""The 1 ms runtime: a run's resources, the loop and its clocks, telemetry, the logger process, the
dashboard and the emulator child."""
