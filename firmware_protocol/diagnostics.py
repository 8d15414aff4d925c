"""Every process's diagnostics on stderr: the project's own loggers at INFO, and only warnings
and errors from the libraries under them, so that a one-line error stays one line (numexpr,
which asammdf brings in, says "NumExpr defaulting to 2 threads." at INFO on import)."""

from __future__ import annotations

import logging

PROJECT_LOGGERS = ("abs_hil", "rig_sim", "firmware_protocol", "sil_harness", "__main__")


def show_project_logs(level: int = logging.INFO) -> None:
    """Messages as they are, on stderr: the project's at `level`, everyone else's from WARNING."""
    logging.basicConfig(format="%(message)s", level=logging.WARNING)
    for name in PROJECT_LOGGERS:
        logging.getLogger(name).setLevel(level)
