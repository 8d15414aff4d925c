"""What a run tells its Rerun dashboard, and where the viewers listen.

One typed value from the command line (`--rerun`, `--rerun-url`) to the loop, the logger
process (as JSON, `as_json`/`from_json`) and the emulator child (as its arguments). The
run fills in what only it knows when it starts (`for_run`).
"""

from __future__ import annotations

import dataclasses
import urllib.parse
from dataclasses import dataclass, field
from typing import Any

RERUN_MODES = ("save", "spawn", "connect", "serve", "off")
VIEWER_GRPC_PORT = 9876  # the viewer that spawn and serve start, and abs-hil show's
VIEWER_WEB_PORT = 9090   # serve's and abs-hil show --web's web viewer
VIEWER_GRPC_URL = f"rerun+http://127.0.0.1:{VIEWER_GRPC_PORT}/proxy"


def web_viewer_url(web_port: int = VIEWER_WEB_PORT, grpc_port: int = VIEWER_GRPC_PORT) -> str:
    """The address to open in a browser: the web viewer, told where its data comes from."""
    data = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(data, safe='')}"


@dataclass(frozen=True)
class RerunOptions:
    mode: str = "save"                  # one of RERUN_MODES; every mode but off writes run.rrd
    url: str | None = VIEWER_GRPC_URL   # the viewer that connect streams to
    # Set by the run as it starts (for_run):
    recording_id: str | None = None     # shared with the emulator, which logs its truth
    thresholds_kmh: dict[str, float] = field(default_factory=dict)  # drawn on the speed plot
    sliding_slope_per_s: float | None = None  # Fig. 7's sliding line on the phase plane

    def __post_init__(self) -> None:
        if self.mode not in RERUN_MODES:
            raise ValueError(f"rerun mode {self.mode!r}: allowed {', '.join(RERUN_MODES)}")

    def for_run(self, recording_id: str, thresholds_kmh: dict[str, float],
                sliding_slope_per_s: float | None) -> RerunOptions:
        return dataclasses.replace(self, recording_id=recording_id, thresholds_kmh=dict(thresholds_kmh),
                                   sliding_slope_per_s=sliding_slope_per_s)

    def as_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> RerunOptions:
        return cls(**value)


RERUN_OFF = RerunOptions(mode="off")
