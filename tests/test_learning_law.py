"""The NFFC and its learning laws against the paper's equations, one step worked by hand."""

import math

import pytest

from abs_hil.control.learning import LearningRates, SlidingModeLearning, smooth_sign
from abs_hil.control.nffc import NeuroFuzzyNetwork

PERIOD = 0.001


def paper_network():
    return NeuroFuzzyNetwork((0.0, 0.015, 0.03), (0.01, 0.01, 0.01), (1.0, 3.0, 7.0),
                             (2.0, 2.0, 2.0), error_scale=0.03, rate_scale=7.0)


def test_inputs_are_normalised_and_mf_parameters_read_back_unnormalised():
    net = paper_network()
    assert net.ca == pytest.approx([0.0, 0.5, 1.0])
    assert net.sb == pytest.approx([2 / 7] * 3)
    centres, widths = net.mf_params()
    assert centres == pytest.approx([0.0, 0.015, 0.03, 1.0, 3.0, 7.0])
    assert widths == pytest.approx([0.01, 0.01, 0.01, 2.0, 2.0, 2.0])


def test_forward_is_the_normalised_weighted_sum_of_rule_outputs():
    net = paper_network()
    net.f = [float(k) for k in range(9)]
    e, edot = 0.01, 2.5
    x1, x2 = e / 0.03, edot / 7.0
    mu_a = [math.exp(-((x1 - c) / s) ** 2) for c, s in zip(net.ca, net.sa, strict=True)]    # (9)
    mu_b = [math.exp(-((x2 - c) / s) ** 2) for c, s in zip(net.cb, net.sb, strict=True)]
    w = [mu_a[i] * mu_b[j] for i in range(3) for j in range(3)]                 # (8)
    expected = sum(wk * k for k, wk in enumerate(w)) / sum(w)                   # (11)
    assert net.forward(e, edot) == pytest.approx(expected, rel=1e-12)
    assert sum(net.wbar) == pytest.approx(1.0)


def test_far_inputs_give_no_nan():
    net = paper_network()
    assert math.isfinite(net.forward(50.0, -1e4))


def test_smooth_sign_is_eq_33():
    assert smooth_sign(0.05, 0.05) == pytest.approx(0.5)
    assert smooth_sign(-10.0, 0.05) == pytest.approx(-10 / 10.05)


def test_printed_law_one_step_by_hand():
    rates = LearningRates(law="printed", weight_rate=100.0, mf_rate=0.5, width_min=1e-6, weight_limit_nm=50)
    net = paper_network()
    net.f = [0.1 * k for k in range(9)]
    net.forward(0.012, 1.8)
    x1, x2 = net.x1, net.x2
    ca, sa, cb, sb = list(net.ca), list(net.sa), list(net.cb), list(net.sb)
    wbar, f = list(net.wbar), list(net.f)
    tau_c = 0.2
    sgn = tau_c / (abs(tau_c) + 0.05)                                      # (33)

    SlidingModeLearning(rates, PERIOD).step(net, tau_c)

    s_a = [x1 - c for c in ca]
    s_b = [x2 - c for c in cb]
    na = max(sum(v * v for v in s_a), 0.001)
    nb = max(sum(v * v for v in s_b), 0.001)
    for i in range(3):
        assert net.ca[i] == pytest.approx(ca[i] - s_a[i] / na * 0.5 * sgn * PERIOD)   # (22)
        assert net.sa[i] == pytest.approx(sa[i] - s_a[i] / na * 0.5 * sgn * PERIOD)   # (24)
        assert net.cb[i] == pytest.approx(cb[i] - s_b[i] / nb * 0.5 * sgn * PERIOD)   # (23)
        assert net.sb[i] == pytest.approx(sb[i] - s_b[i] / nb * 0.5 * sgn * PERIOD)   # (25)
    nw = max(sum(w * w for w in wbar), 0.001)
    for k in range(9):
        assert net.f[k] == pytest.approx(f[k] - wbar[k] / nw * 100.0 * sgn * PERIOD)  # (26)


def test_variant_law_moves_centres_with_the_input_and_shrinks_widths_for_positive_tau_c():
    rates = LearningRates(law="variant", mf_rate=0.5, width_min=1e-6)
    net = paper_network()
    law = SlidingModeLearning(rates, PERIOD)
    net.forward(0.010, 1.0)
    law.step(net, 1.0)
    ca, sa = list(net.ca), list(net.sa)
    net.forward(0.013, 1.0)
    x1 = net.x1
    law.step(net, 1.0)
    dx1 = (0.013 - 0.010) / 0.03
    sgn = 1.0 / 1.05
    for i in range(3):
        assert net.ca[i] == pytest.approx(ca[i] + dx1)
        assert net.sa[i] == pytest.approx(sa[i] - sa[i] ** 3 / ((x1 - ca[i]) ** 2 + 0.001) * 0.5 * sgn * PERIOD)


def test_widths_stay_positive_and_weights_bounded():
    rates = LearningRates(weight_rate=1e6, mf_rate=1e6, width_min=0.05, weight_limit_nm=5.0)
    net = paper_network()
    law = SlidingModeLearning(rates, PERIOD)
    for k in range(200):
        net.forward(0.02 * math.sin(k), 3.0 * math.cos(k))
        law.step(net, 10.0 if k % 3 else -10.0)
    assert min(net.sa + net.sb) >= 0.05
    assert max(abs(f) for f in net.f) <= 5.0
