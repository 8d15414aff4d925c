"""A run's Rerun recording as both sides log it: two streams of one recording, and how
they close.

The file's stream gets every row; a live viewer's stream, when there is one, one row in
LIVE_EVERY (a software-rendered web viewer drawing every cycle took 1.4 of two cores).
Both sides send a batch every BATCH_S: each batch makes a live viewer redraw, and beside
a software-rendered browser on two cores a normal-priority loop missed 3.9-4.5 % of its
cycles at 1 s, 6.7-7.2 % at 0.2 s. A live viewer lags by up to that.

A live viewer that is not there, or went away, must not cost the run its files. Rerun's
flush raises when its gRPC sink has not connected; a stream to a file never does. So
the file's stream is flushed as usual and a live one for at most LIVE_FLUSH_S, and what
it could not deliver is said once and dropped (the .rrd on disk has it all).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

LIVE_FLUSH_S = 1.0
LIVE_EVERY = 10   # rows: the live viewer gets 100 a second of the 1 ms loop's
BATCH_S = 1.0


class Streams:
    """(stream, step) pairs: the file's at step 1, then the live viewer's, if any."""

    def __init__(self, rr: Any, recording_id: str | None, path: Path, url: str | None, blueprint: Any = None):
        sinks = {"default_blueprint": blueprint} if blueprint is not None else {}
        file = rr.RecordingStream("abs-hil", recording_id=recording_id)
        file.set_sinks(rr.FileSink(str(path)), **sinks)
        self.pairs = [(file, 1)]
        if url is not None:
            live = rr.RecordingStream("abs-hil", recording_id=file.get_recording_id())
            live.set_sinks(rr.GrpcSink(url), **sinks)
            self.pairs.append((live, LIVE_EVERY))

    def __iter__(self) -> Iterator[tuple[Any, int]]:
        return iter(self.pairs)

    @staticmethod
    def kept(step: int, first: int) -> slice:
        """The rows of a batch, starting at row `first` of the run, that a stream of `step` keeps."""
        return slice((-first) % step, None, step)

    def close(self, log: logging.Logger, who: str) -> None:
        for rec, step in self.pairs:
            close_stream(rec, live=step > 1, log=log, who=who)


def close_stream(rec: Any, live: bool, log: logging.Logger, who: str) -> None:
    try:
        rec.flush(**({"timeout_sec": LIVE_FLUSH_S} if live else {}))
    except RuntimeError as exc:
        if not live:
            raise
        log.warning("%s: the live viewer did not take the end of the run (%s); the .rrd file has all of it",
                    who, str(exc).splitlines()[0])
    rec.disconnect()
