"""The NFFC's forward pass and learning step are written out for the 1 ms loop
(abs_hil/control/nffc.py, learning.py); here is their plain form, a list per layer as the
paper writes eqs. (8)-(13) and (22)-(26), and a check that the two agree bit for bit on
inputs hypothesis draws, overflow and NaN included. Only a NaN's sign may differ (which of
two NaNs an addition keeps is the compiler's choice); no comparison the controller makes
can tell them apart."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from abs_hil.control.learning import LearningRates, SlidingModeLearning, smooth_sign
from abs_hil.control.nffc import NeuroFuzzyNetwork

PERIOD_S = 0.001


def plain_forward(net: NeuroFuzzyNetwork, error: float, error_rate: float) -> float:
    x1 = error / net.error_scale
    x2 = error_rate / net.rate_scale
    net.x1, net.x2 = x1, x2
    mu_a = [math.exp(-((x1 - c) / s) ** 2) for c, s in zip(net.ca, net.sa, strict=True)]  # (9)
    mu_b = [math.exp(-((x2 - c) / s) ** 2) for c, s in zip(net.cb, net.sb, strict=True)]
    w = [a * b for a in mu_a for b in mu_b]  # (8), (10)
    total = sum(w)
    for k, wk in enumerate(w):
        net.wbar[k] = wk / total if total > 1e-300 else 1.0 / len(w)  # (13)
    return sum(wb * fk for wb, fk in zip(net.wbar, net.f, strict=True))  # (12)


def plain_step(law: SlidingModeLearning, net: NeuroFuzzyNetwork, tau_c: float) -> None:
    r = law.rates
    sgn = smooth_sign(tau_c, r.delta)
    x1, x2 = net.x1, net.x2
    step = sgn * r.mf_rate * law.period_s
    if r.law == "printed":
        for centres, widths, x in ((net.ca, net.sa, net.x1), (net.cb, net.sb, net.x2)):  # (22)-(25)
            s = [x - c for c in centres]
            k = step / max(sum(v * v for v in s), r.denominator_floor)
            for i, si in enumerate(s):
                centres[i] -= si * k
                widths[i] = max(widths[i] - si * k, r.width_min)
    else:
        law._variant_mf_step(net, step)  # not rewritten: the loop's default law is the printed one
    norm = max(sum(w * w for w in net.wbar), r.denominator_floor)  # (26)
    gain = sgn * r.weight_rate * law.period_s / norm
    for k, w in enumerate(net.wbar):
        net.f[k] = min(max(net.f[k] - w * gain, -r.weight_limit_nm), r.weight_limit_nm)
    law._prev_x1, law._prev_x2 = x1, x2


def _bits(x: float) -> bytes:
    return b"nan" if math.isnan(x) else struct.pack("<d", x)


def _state(net: NeuroFuzzyNetwork, out: float | None) -> list[bytes]:
    return [_bits(v) for v in (-1.0 if out is None else out, net.x1, net.x2, *net.wbar, *net.f, *net.ca, *net.sa,
                                *net.cb, *net.sb)]


def _cycle(forward, step, net, law, error: float, error_rate: float, tau_c: float) -> tuple[float | None, str | None]:
    """One braking cycle's forward pass and learning step: tau_n, or the error that ended it."""
    try:
        tau_n = forward(net, error, error_rate)
        step(law, net, tau_c)
        return tau_n, None
    except (OverflowError, ZeroDivisionError) as exc:
        return None, type(exc).__name__


def _fast_forward(net, error, error_rate):
    return net.forward(error, error_rate)


def _fast_step(law, net, tau_c):
    law.step(net, tau_c)


# Mostly what the loop sees, with the edges a corrupt sample or a diverged weight brings.
values = st.one_of(st.floats(-0.2, 0.2), st.floats(-50.0, 50.0), st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e308]))


@settings(max_examples=300, deadline=None)
@given(law=st.sampled_from(["printed", "variant"]), weight_rate=st.floats(1.0, 400.0), mf_rate=st.floats(0.01, 2.0),
       delta=st.floats(0.01, 6.0), floor=st.sampled_from([0.001, 1e-9, 0.5]), width_min=st.sampled_from([0.05, 0.5]),
       limit=st.floats(0.5, 30.0), f0=st.lists(values, min_size=9, max_size=9),
       steps=st.lists(st.tuples(values, values, values), min_size=1, max_size=30))
def test_the_written_out_network_and_law_equal_their_plain_form_bit_for_bit(law, weight_rate, mf_rate, delta, floor,
                                                                            width_min, limit, f0, steps):
    rates = LearningRates(law=law, weight_rate=weight_rate, mf_rate=mf_rate, delta=delta, denominator_floor=floor,
                          width_min=width_min, weight_limit_nm=limit)
    mfs = ((0.0, 0.015, 0.03), (0.03, 0.03, 0.03), (1.0, 3.0, 7.0), (2.0, 2.0, 2.0), 0.03, 7.0)
    fast, plain = NeuroFuzzyNetwork(*mfs), NeuroFuzzyNetwork(*mfs)
    fast_law, plain_law = SlidingModeLearning(rates, PERIOD_S), SlidingModeLearning(rates, PERIOD_S)
    fast.f, plain.f = list(f0), list(f0)
    for error, error_rate, tau_c in steps:
        a, a_exc = _cycle(_fast_forward, _fast_step, fast, fast_law, error, error_rate, tau_c)
        b, b_exc = _cycle(plain_forward, plain_step, plain, plain_law, error, error_rate, tau_c)
        assert a_exc == b_exc
        if a_exc:
            return  # the same error, from the same operation: the loop ends the run (INTERNAL) either way
        assert _state(fast, a) == _state(plain, b)


def test_a_network_of_another_size_is_refused():
    import pytest
    with pytest.raises(ValueError, match="3 MFs per input"):
        NeuroFuzzyNetwork((0.0, 0.1), (0.1, 0.1), (1.0, 3.0, 7.0), (2.0, 2.0, 2.0), 0.03, 7.0)
