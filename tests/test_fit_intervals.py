"""The fit's confidence intervals (rig_sim.fit.window_covariance) with residuals that share
an error within a window, as a simulated window's residuals share its starting speeds'."""

import numpy as np

from rig_sim.fit import window_covariance


def test_the_window_covariance_matches_the_spread_of_repeated_fits_where_the_naive_one_is_too_narrow():
    rng = np.random.default_rng(28)
    windows, per_window = 40, 50
    groups = np.repeat(np.arange(windows), per_window)
    # A regressor that, like a parameter's effect on the angles, grows through each window.
    x = np.column_stack([np.ones(windows * per_window), np.tile(np.linspace(0.0, 1.0, per_window), windows)
                         + rng.normal(0.0, 0.1, windows * per_window)])
    estimates, robust_sd, naive_sd = [], [], []
    for _ in range(400):
        noise = (rng.normal(0.0, 1.0, windows)[groups] * x[:, 1]  # a window's shared error, growing in it
                 + rng.normal(0.0, 0.2, len(groups)))
        beta, *_ = np.linalg.lstsq(x, noise, rcond=None)
        r = noise - x @ beta
        estimates.append(beta[1])
        robust_sd.append(np.sqrt(window_covariance(x, r, groups)[1, 1]))
        naive_sd.append(np.sqrt(np.linalg.inv(x.T @ x)[1, 1] * (r @ r) / (len(r) - 2)))
    spread = np.std(estimates)
    # The sandwich is consistent for errors shared within a window: its mean came out 0.98 of
    # the spread over these 400 fits (25 % allowed for 40 windows); sigma^2 (X'X)^-1 treats the
    # 2 000 residuals as independent and came out 3.7 times too small (half allowed).
    assert abs(np.mean(robust_sd) / spread - 1) < 0.25
    assert np.mean(naive_sd) < spread / 2


def test_a_singular_jacobian_gives_infinite_intervals():
    j = np.ones((10, 2))  # two parameters with the same effect
    cov = window_covariance(j, np.zeros(10), np.arange(10))
    assert np.isinf(np.diag(cov)).all()
