"""A run's Rerun recording as both sides log it: two streams of one recording, and how
they close.

The file's stream gets every row; a live viewer's stream, when there is one, one row in
`live_every` (a software-rendered web viewer drawing every cycle took 1.4 of two cores).

A live viewer that is not there, or went away, must not cost the run its files. Rerun's
flush raises when its gRPC sink has not connected; a stream to a file never does. So
the file's stream is flushed as usual and a live one for at most LIVE_FLUSH_S, and what
it could not deliver is said once and dropped (the .rrd on disk has it all).
"""

from __future__ import annotations

import logging
from pathlib import Path

LIVE_FLUSH_S = 1.0


class Streams:
    """(stream, step) pairs: the file's at step 1, then the live viewer's, if any."""

    def __init__(self, rr, recording_id: str | None, path: Path, url: str | None, live_every: int,
                 blueprint=None):
        sinks = {"default_blueprint": blueprint} if blueprint is not None else {}
        self.file = rr.RecordingStream("abs-hil", recording_id=recording_id)
        self.file.set_sinks(rr.FileSink(str(path)), **sinks)
        self.pairs = [(self.file, 1)]
        if url is not None:
            live = rr.RecordingStream("abs-hil", recording_id=self.file.get_recording_id())
            live.set_sinks(rr.GrpcSink(url), **sinks)
            self.pairs.append((live, live_every))

    def __iter__(self):
        return iter(self.pairs)

    @staticmethod
    def kept(step: int, first: int) -> slice:
        """The rows of a batch, starting at row `first` of the run, that a stream of `step` keeps."""
        return slice((-first) % step, None, step)

    def close(self, log: logging.Logger, who: str) -> None:
        for rec, step in self.pairs:
            close_stream(rec, live=step > 1, log=log, who=who)


def close_stream(rec, live: bool, log: logging.Logger, who: str) -> None:
    try:
        rec.flush(**({"timeout_sec": LIVE_FLUSH_S} if live else {}))
    except RuntimeError as exc:
        if not live:
            raise
        log.warning("%s: the live viewer did not take the end of the run (%s); the .rrd file has all of it",
                    who, str(exc).splitlines()[0])
    rec.disconnect()
