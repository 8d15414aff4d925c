"""Reading a run's Rerun recording back in tests: one scalar series, in time order."""

import numpy as np
from rerun.chunk import RrdReader


def timed_series(rrd, entity, timeline="time"):
    """(times in s, values) of one scalar series, in time order."""
    chunks = RrdReader(str(rrd)).stream().filter(content=entity, is_static=False,
                                                 components="Scalars:scalars").to_chunks()
    times, values = [], []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        times.extend(batch.column(timeline).cast("int64").to_pylist())  # nanoseconds
        values.extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
    order = np.argsort(np.array(times), kind="stable")
    return np.array(times)[order] * 1e-9, np.array(values)[order]


def series(rrd, entity):
    return timed_series(rrd, entity)[1]
