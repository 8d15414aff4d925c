"""Runs in a row: the identification experiments, the bench against cyclictest, the soak and its sampler."""
