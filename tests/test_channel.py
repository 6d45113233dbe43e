"""Radio channel (SPEC section 5): formulas against hand-computed values, drop rates
against the fading-averaged formula, the range limit, the variance reading and the
rate cap."""

import math

import numpy as np
import pytest
from scipy import integrate

from sitl.radio.channel import (
    ChannelParams,
    RadioChannel,
    TokenBucket,
    bit_error_rate,
    drop_probability,
    expected_drop_probability,
    mean_rx_power,
    rx_std_db,
)


def test_mean_rx_power_hand_values():
    # mu = 25 - 40 - 25 log10(d)
    assert mean_rx_power(100.0) == pytest.approx(-65.0)
    assert mean_rx_power(10.0) == pytest.approx(-40.0)
    assert mean_rx_power(500.0) == pytest.approx(-15.0 - 25.0 * math.log10(500.0))
    assert mean_rx_power(500.0) == pytest.approx(-82.474250108)
    assert mean_rx_power(500.01) == -np.inf
    with pytest.raises(ValueError):
        mean_rx_power(-1.0)


def test_ber_and_drop_hand_values():
    rx = -82.474250108  # 500 m
    snr = 10 ** ((rx + 90.0) / 10.0)  # 5.6573
    ber = math.erfc(math.sqrt(snr))
    assert ber == pytest.approx(7.6937e-4, rel=1e-3)
    assert bit_error_rate(rx) == pytest.approx(ber, rel=1e-12)
    assert drop_probability(rx, 100) == pytest.approx(1 - (1 - ber) ** 100, rel=1e-9)
    assert drop_probability(rx, 100) == pytest.approx(0.07408, rel=1e-3)
    # Noise-floor power: SNR = 1, BER = erfc(1).
    assert bit_error_rate(-90.0) == pytest.approx(math.erfc(1.0))
    # Out of range: BER 1, certain drop; zero bytes never drop.
    assert bit_error_rate(-np.inf) == 1.0
    assert drop_probability(-np.inf, 10) == 1.0
    assert drop_probability(-60.0, 0) == 0.0


def test_expected_drop_matches_quadrature():
    p = ChannelParams()
    for d, nb in [(100.0, 50), (300.0, 200), (500.0, 100)]:
        mu = float(mean_rx_power(d))

        def f(z, mu=mu, nb=nb):
            return float(drop_probability(mu + 10.0 * z, nb)) * math.exp(-z * z / 2) / math.sqrt(
                2 * math.pi
            )

        ref, _ = integrate.quad(f, -12, 12, points=[(-90 - mu) / 10.0], limit=200)
        assert expected_drop_probability(d, nb, p) == pytest.approx(ref, abs=1e-6)
    assert expected_drop_probability(600.0, 10, p) == 1.0
    assert expected_drop_probability(100.0, 10, ChannelParams(loss=False)) == 0.0


@pytest.mark.parametrize("d", [100.0, 300.0, 500.0])
def test_delivery_rate_matches_formula(d):
    n, nb = 20000, 100
    ch = RadioChannel(ChannelParams(data_rate_bps=1e12), np.random.default_rng(int(d)))
    delivered = ch.transmit(0, np.full(n, d), nb, t=0.0)
    p_drop = expected_drop_probability(d, nb)
    tol = 4.0 * math.sqrt(p_drop * (1 - p_drop) / n)  # 4 sigma of a binomial proportion
    assert abs((1.0 - delivered.mean()) - p_drop) < tol
    assert 0.0 < p_drop < 1.0


def test_never_delivered_beyond_d_max():
    ch = RadioChannel(ChannelParams(data_rate_bps=1e12), np.random.default_rng(5))
    for d in (500.001, 501.0, 800.0, 5000.0):
        assert not ch.transmit(0, np.full(5000, d), 1, t=0.0).any()
    ch = RadioChannel(ChannelParams(loss=False), np.random.default_rng(5))
    assert ch.transmit(0, [10.0, 499.0, 501.0], 100, 0.0).tolist() == [True, True, False]


def test_sigma_as_variance_switch():
    p = ChannelParams(sigma_is_variance=True)
    assert rx_std_db(p) == pytest.approx(math.sqrt(10.0))
    ch = RadioChannel(p, np.random.default_rng(3))
    rx = ch.sample_rx(np.full(40000, 200.0))
    assert rx.std() == pytest.approx(math.sqrt(10.0), rel=0.03)
    assert rx.mean() == pytest.approx(float(mean_rx_power(200.0)), abs=0.1)
    # Narrower fading: at 300 m (mean SNR ~13 dB) fewer drops than with std 10 dB.
    assert expected_drop_probability(300.0, 100, p) < expected_drop_probability(300.0, 100)


def test_rate_cap_token_bucket():
    b = TokenBucket(rate_bytes_per_s=1000.0, capacity_bytes=500.0)
    assert b.admit(400, 0.0)
    assert not b.admit(200, 0.0)  # 100 left
    assert b.admit(200, 0.1)  # refilled by 100
    assert not b.admit(1, 0.1)
    # 1 Mbit/s cap, 0.1 s burst: 12 500 bytes at once, then the rest is refused.
    ch = RadioChannel(ChannelParams(loss=False), np.random.default_rng(0))
    ok = [bool(ch.transmit(1, [10.0], 1000, t=0.0)[0]) for _ in range(20)]
    assert sum(ok) == 12 and ch.rate_limited == 8
    # Another sender has its own budget.
    assert ch.transmit(2, [10.0], 1000, t=0.0)[0]
    # One second later the first sender may send again.
    assert ch.transmit(1, [10.0], 1000, t=1.0)[0]


def test_seeded_repeatable():
    def run(seed):
        ch = RadioChannel(ChannelParams(), np.random.default_rng(seed))
        return ch.transmit(0, np.full(100, 400.0), 80, 0)

    a, b = run(42), run(42)
    assert (a == b).all()


@pytest.mark.parametrize("params", [ChannelParams(), ChannelParams(sigma_db=30.0),
                                    ChannelParams(loss=False)])
def test_transmit_from_mean_power_is_transmit(params):
    rng = np.random.default_rng(3)
    a = RadioChannel(params, np.random.default_rng(9))
    b = RadioChannel(params, np.random.default_rng(9))
    for k in range(200):
        d = rng.uniform(0.0, 900.0, int(rng.integers(1, 30)))
        nb = int(rng.integers(1, 300))
        mu = mean_rx_power(d, params)
        idx = np.flatnonzero(np.isfinite(mu)) if k % 2 else None
        assert (a.transmit(4, d, nb, 0.01 * k) == b.transmit_mean(4, mu, nb, 0.01 * k,
                                                                  idx)).all()
    assert a.rate_limited == b.rate_limited
