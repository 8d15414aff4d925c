"""`abs-hil export`: a finished run folder in the formats other tools open, one module per format."""
