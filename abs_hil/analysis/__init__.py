"""After a run: the summary, metrics, the verdict, replay, the report and figures, JUnit. Reads
records, never a live cycle."""
