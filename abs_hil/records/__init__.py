"""What a run leaves: the row types and their columns, traces, the run folder read back."""
