"""The control law: PD (7) + NFFC (12) with sliding-mode learning, the estimator, the baselines.

Pure math on numbers: nothing here imports the runtime, the records or a bus."""
