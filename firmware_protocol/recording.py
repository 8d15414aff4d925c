"""Closing a Rerun recording stream, for both sides: a live viewer that is not there, or
went away, must not cost the run its files.

Rerun's flush raises when its gRPC sink has not connected; a stream to a file never
does. So the files' stream is flushed as usual and a live one for at most LIVE_FLUSH_S,
and what it could not deliver is said once and dropped (the .rrd on disk has it all).
"""

from __future__ import annotations

import logging

LIVE_FLUSH_S = 1.0


def close_stream(rec, live: bool, log: logging.Logger, who: str) -> None:
    try:
        rec.flush(**({"timeout_sec": LIVE_FLUSH_S} if live else {}))
    except RuntimeError as exc:
        if not live:
            raise
        log.warning("%s: the live viewer did not take the end of the run (%s); the .rrd file has all of it",
                    who, str(exc).splitlines()[0])
    rec.disconnect()
