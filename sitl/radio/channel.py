"""Radio channel model of the simulated mesh (paper section II-B, SPEC section 5).

Pure model: it takes distances, message sizes, the simulated time and a
``numpy.random.Generator``; it owns no clock and does no I/O.

The model is the one of the MBZIRC simulator's communication plugin (gz-sim
RFComms), with the sign of the path loss as the simulator applies it:

* beyond ``d_max`` (500 m) nothing arrives (paper eq. (8), first branch);
* received power :math:`Rx \\sim \\mathcal{N}(\\mu, \\sigma^2)` with
  :math:`\\mu = Tx - l_0 - 10 f_e \\log_{10}(d)` (paper eq. (8); the paper prints
  ``+`` in front of the path loss, a typo) and :math:`\\sigma = 10` dB (eq. (9));
  gz-sim reads its ``sigma`` parameter as a *variance*, so
  ``sigma_is_variance=True`` offers that reading (std = sqrt(10) dB);
* bit error ratio :math:`BER = \\mathrm{erfc}(\\sqrt{10^{(Rx - N_f)/10}})` (eq. (10));
* drop probability of a message of :math:`N_B` bytes
  :math:`P_{drop} = 1 - e^{N_B \\log(1 - BER)}` (eq. (11), :math:`N_B` in bytes as
  the paper and the SPEC write it);
* a data-rate cap per network segment, here a token bucket per transmitter over
  simulated time (default 1 Mbit/s as the MBZIRC world).
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import erfc

__all__ = [
    "ChannelParams",
    "RadioChannel",
    "TokenBucket",
    "bit_error_rate",
    "drop_probability",
    "expected_drop_probability",
    "mean_rx_power",
    "rx_std_db",
]

_Pos = Annotated[float, msgspec.Meta(gt=0.0)]
_NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]


class ChannelParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the radio channel (a ``[radio]`` table of a scenario file).

    Attributes
    ----------
    d_max_m : float
        Communication range; nothing is delivered beyond it.
    tx_power_dbm : float
        Transmit power ``Tx`` [dBm].
    l0_db : float
        Path loss at 1 m ``l0`` [dB].
    fading_exponent : float
        Path-loss exponent ``f_e``.
    sigma_db : float
        Fading parameter ``sigma`` [dB]; the standard deviation of Rx unless
        ``sigma_is_variance``.
    sigma_is_variance : bool
        Read ``sigma_db`` as a variance as gz-sim RFComms does (std = sqrt(sigma)).
    noise_floor_dbm : float
        Noise floor ``Nf`` [dBm].
    data_rate_bps : float
        Data-rate cap per transmitter [bit/s].
    burst_s : float
        Size of the token bucket, as seconds of traffic at the cap.
    loss : bool
        ``False`` disables fading loss (every message within ``d_max`` arrives);
        the range limit and the rate cap still apply. For deterministic tests.
    """

    d_max_m: _Pos = 500.0
    tx_power_dbm: float = 25.0
    l0_db: float = 40.0
    fading_exponent: _Pos = 2.5
    sigma_db: _NonNeg = 10.0
    sigma_is_variance: bool = False
    noise_floor_dbm: float = -90.0
    data_rate_bps: _Pos = 1.0e6
    burst_s: _Pos = 0.1
    loss: bool = True


def rx_std_db(params: ChannelParams) -> float:
    """Standard deviation of the received power [dB] under either reading of sigma."""
    return math.sqrt(params.sigma_db) if params.sigma_is_variance else params.sigma_db


def mean_rx_power(
    distance_m: ArrayLike, params: ChannelParams | None = None
) -> NDArray[np.float64]:
    """Mean received power μ [dBm] at ``distance_m`` (paper eq. (8), loss subtracted).

    .. math:: \\mu = Tx - l_0 - 10 f_e \\log_{10} d, \\quad d \\le d_{max};
              \\qquad \\mu = -\\infty, \\quad d > d_{max}

    Distances below 1 m are clamped to 1 m (the reference distance of ``l0``).
    """
    p = params or ChannelParams()
    d = np.asarray(distance_m, dtype=float)
    if np.any(d < 0) or np.any(np.isnan(d)):
        raise ValueError("distance must be a non-negative number")
    mu = p.tx_power_dbm - p.l0_db - 10.0 * p.fading_exponent * np.log10(np.maximum(d, 1.0))
    return np.where(d > p.d_max_m, -np.inf, mu)


def bit_error_rate(rx_dbm: ArrayLike, noise_floor_dbm: float = -90.0) -> NDArray[np.float64]:
    """Bit error ratio at received power ``rx_dbm`` (paper eq. (10)).

    .. math:: BER = \\mathrm{erfc}\\left(\\sqrt{10^{(Rx - N_f)/10}}\\right)

    ``Rx = -inf`` (out of range) gives BER = 1.
    """
    rx = np.asarray(rx_dbm, dtype=float)
    with np.errstate(over="ignore"):
        snr = np.power(10.0, (rx - noise_floor_dbm) / 10.0)
    return erfc(np.sqrt(snr))


def drop_probability(
    rx_dbm: ArrayLike, n_bytes: ArrayLike, noise_floor_dbm: float = -90.0
) -> NDArray[np.float64]:
    """Probability that a message of ``n_bytes`` bytes received at ``rx_dbm`` is lost.

    .. math:: P_{drop} = 1 - e^{N_B \\log(1 - BER)}   \\quad\\text{(paper eq. (11))}

    Computed with ``log1p`` so that tiny BERs keep their precision.
    """
    ber = bit_error_rate(rx_dbm, noise_floor_dbm)
    nb = np.asarray(n_bytes, dtype=float)
    if np.any(nb < 0):
        raise ValueError("message size must be non-negative")
    with np.errstate(divide="ignore"):
        log_keep = nb * np.log1p(-ber)
    return -np.expm1(log_keep)


# Standard-normal quadrature grid for the fading average: ±9 σ covers all but
# 2e-19 of the mass; the integrand is smooth, so the trapezoidal rule on 4001
# nodes is accurate to far below any Monte-Carlo tolerance.
_Z = np.linspace(-9.0, 9.0, 4001)
_PHI = np.exp(-0.5 * _Z**2) / math.sqrt(2.0 * math.pi)


def expected_drop_probability(
    distance_m: float, n_bytes: int, params: ChannelParams | None = None
) -> float:
    """Drop probability of one message averaged over the fading distribution.

    .. math:: \\bar P_{drop}(d, N_B) = \\int P_{drop}(\\mu(d) + \\sigma z, N_B)\\,\\varphi(z)\\,dz

    with φ the standard normal density, by the trapezoidal rule over z ∈ [-9, 9].
    Returns 1 beyond ``d_max`` and, with ``loss=False``, 0 within it.
    """
    p = params or ChannelParams()
    mu = float(mean_rx_power(distance_m, p))
    if not math.isfinite(mu):
        return 1.0
    if not p.loss:
        return 0.0
    s = rx_std_db(p)
    if s == 0.0:
        return float(drop_probability(mu, n_bytes, p.noise_floor_dbm))
    pd = drop_probability(mu + s * _Z, n_bytes, p.noise_floor_dbm)
    return float(np.clip(np.trapezoid(pd * _PHI, _Z), 0.0, 1.0))


class TokenBucket:
    """Token bucket over simulated time: ``rate`` bytes/s, ``capacity`` bytes.

    A message is admitted when the bucket holds at least its size; admitting it
    removes that many tokens. Time only moves forward: an older ``t`` is read as
    the last one seen.
    """

    def __init__(self, rate_bytes_per_s: float, capacity_bytes: float) -> None:
        self.rate = float(rate_bytes_per_s)
        self.capacity = float(capacity_bytes)
        self.tokens = self.capacity
        self.t_last: float | None = None

    def admit(self, n_bytes: int, t: float) -> bool:
        if self.t_last is not None and t > self.t_last:
            self.tokens = min(self.capacity, self.tokens + (t - self.t_last) * self.rate)
        if self.t_last is None or t > self.t_last:
            self.t_last = t
        if n_bytes <= self.tokens:
            self.tokens -= n_bytes
            return True
        return False


class RadioChannel:
    """Stochastic single-hop radio channel with a per-transmitter rate cap.

    Parameters
    ----------
    params : ChannelParams
        Channel parameters.
    rng : numpy.random.Generator
        The only source of randomness.

    Examples
    --------
    >>> ch = RadioChannel(ChannelParams(), np.random.default_rng(1))
    >>> ch.transmit(sender=7, distances_m=[100.0, 800.0], n_bytes=60, t=0.0).tolist()
    [True, False]
    """

    def __init__(self, params: ChannelParams | None = None, rng: np.random.Generator | None = None):
        self.params = params or ChannelParams()
        if rng is None:
            raise ValueError("RadioChannel needs a seeded numpy.random.Generator")
        self.rng = rng
        self._std = rx_std_db(self.params)
        self._buckets: dict[int, TokenBucket] = {}
        self.rate_limited = 0  # messages refused by the rate cap

    def _bucket(self, sender: int) -> TokenBucket:
        b = self._buckets.get(sender)
        if b is None:
            rate = self.params.data_rate_bps / 8.0
            b = TokenBucket(rate, rate * self.params.burst_s)
            self._buckets[sender] = b
        return b

    def sample_rx(self, distances_m: ArrayLike) -> NDArray[np.float64]:
        """Draw one received power per distance (``-inf`` beyond ``d_max``)."""
        mu = mean_rx_power(distances_m, self.params)
        z = self.rng.standard_normal(mu.shape)
        return mu + rx_std_db(self.params) * z

    def transmit(
        self, sender: int, distances_m: ArrayLike, n_bytes: int, t: float
    ) -> NDArray[np.bool_]:
        """Send one message of ``n_bytes`` from ``sender``; which receivers get it.

        One fading draw and one loss draw per receiver (each delivery is a single
        hop). If the sender's rate cap refuses the message, nobody gets it.

        Parameters
        ----------
        sender : int
            Transmitter id (selects its token bucket).
        distances_m : array_like
            Distance from the sender to each receiver at send time [m].
        n_bytes : int
            Message size in bytes (``N_B``).
        t : float
            Simulated send time [s].

        Returns
        -------
        numpy.ndarray of bool
            ``delivered[k]`` for receiver ``k``.
        """
        d = np.atleast_1d(np.asarray(distances_m, dtype=float))
        in_range = d <= self.params.d_max_m
        if not self._bucket(sender).admit(int(n_bytes), t):
            self.rate_limited += 1
            return np.zeros(d.shape, dtype=bool)
        if not self.params.loss:
            return in_range
        ok = np.zeros(d.shape, dtype=bool)
        ok[self._draw(mean_rx_power(d, self.params), n_bytes, np.flatnonzero(in_range))] = True
        return ok

    def transmit_mean(
        self, sender: int, mean_dbm: NDArray[np.float64], n_bytes: int, t: float,
        in_range: NDArray[np.intp] | None = None,
    ) -> NDArray[np.bool_]:
        """:meth:`transmit` from the receivers' mean received power instead of distances.

        ``mean_dbm`` is :func:`mean_rx_power` of the distances (``-inf`` beyond
        ``d_max``) and ``in_range``, if given, the indices where it is finite: for a
        caller that keeps both between messages while nobody moves. Same draws, same
        result as :meth:`transmit`.
        """
        mu = np.atleast_1d(mean_dbm)
        ok = np.zeros(mu.shape, dtype=bool)
        ok[self.receivers(sender, mu, n_bytes, t, in_range)] = True
        return ok

    def receivers(
        self, sender: int, mean_dbm: NDArray[np.float64], n_bytes: int, t: float,
        in_range: NDArray[np.intp] | None = None,
    ) -> NDArray[np.intp]:
        """:meth:`transmit_mean` as the indices of the receivers that got the message."""
        mu = mean_dbm
        if in_range is None:
            in_range = np.flatnonzero(mu > -np.inf)
        bucket = self._buckets.get(sender) or self._bucket(sender)
        if not bucket.admit(int(n_bytes), t):
            self.rate_limited += 1
            return in_range[:0]
        if not self.params.loss:
            return in_range
        return self._draw(mu, n_bytes, in_range)

    def _draw(self, mu: NDArray[np.float64], n_bytes: int,
              idx: NDArray[np.intp]) -> NDArray[np.intp]:
        # One fading draw, then one loss draw, per receiver (in range or not: the
        # generator's sequence does not depend on the geometry). The drop probability
        # is only evaluated where it matters, in range (``idx``, mu > -inf); out of
        # range nothing arrives. Elementwise the same operations as drop_probability().
        z = self.rng.standard_normal(mu.shape)
        u = self.rng.random(mu.shape)
        if not idx.size:
            return idx
        nb = float(n_bytes)
        if nb < 0:
            raise ValueError("message size must be non-negative")
        rx = mu[idx] + self._std * z[idx]
        with np.errstate(over="ignore", divide="ignore"):
            snr = np.power(10.0, (rx - self.params.noise_floor_dbm) / 10.0)
            p = -np.expm1(nb * np.log1p(-erfc(np.sqrt(snr))))
        return idx[u[idx] >= p]
