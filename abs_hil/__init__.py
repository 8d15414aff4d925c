"""abs-hil: the neuro-fuzzy ABS slip controller and its real-time runtime."""
