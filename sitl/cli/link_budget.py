"""`albatross link-budget`: what the simulated radio does to one message.

Prints, from the same channel code the SITL uses (:mod:`sitl.radio.channel`), the mean
received power at a distance, the bit error ratio at that mean, and the drop
probability of one message of N bytes averaged over the fading distribution.
"""

from __future__ import annotations

import argparse
import json
import math

from sitl.radio.channel import (
    ChannelParams,
    bit_error_rate,
    drop_probability,
    expected_drop_probability,
    mean_rx_power,
    rx_std_db,
)

__all__ = ["register", "run", "link_budget"]


def _distance(text: str) -> float:
    try:
        d = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"distance must be a number of metres, not {text!r}") from None
    if not math.isfinite(d) or d < 0:
        raise argparse.ArgumentTypeError(f"distance must be finite and >= 0 m, got {text}")
    return d


def _nbytes(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bytes must be a whole number, not {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"bytes must be at least 1, got {n}")
    return n


def link_budget(distance_m: float, n_bytes: int, params: ChannelParams | None = None) -> dict:
    """The link budget of one message as a dict (the CLI's JSON object)."""
    p = params or ChannelParams()
    mu = float(mean_rx_power(distance_m, p))
    in_range = math.isfinite(mu)
    return {
        "distance_m": distance_m,
        "bytes": n_bytes,
        "in_range": in_range,
        "rx_mean_dbm": mu if in_range else None,
        "rx_std_db": rx_std_db(p),
        "ber_at_mean": float(bit_error_rate(mu, p.noise_floor_dbm)),
        "drop_probability_at_mean": float(drop_probability(mu, n_bytes, p.noise_floor_dbm)),
        "drop_probability": expected_drop_probability(distance_m, n_bytes, p),
        "d_max_m": p.d_max_m,
    }


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "link-budget",
        help="received power and message drop probability of the simulated radio",
        description=(
            "Mean received power, BER at that mean and the expected drop probability "
            "of one message (averaged over the fading) at a distance, from the SITL "
            "radio channel model (SPEC section 5)."
        ),
    )
    p.add_argument("--distance", type=_distance, required=True, metavar="D",
                   help="distance between the two radios [m]")
    p.add_argument("--bytes", type=_nbytes, required=True, metavar="N",
                   help="message size [bytes]")
    p.add_argument("--sigma-is-variance", action="store_true",
                   help="read sigma = 10 as a variance, as gz-sim RFComms does (std 3.16 dB)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    params = ChannelParams(sigma_is_variance=args.sigma_is_variance)
    out = link_budget(args.distance, args.bytes, params)
    if out["in_range"]:
        print(f"distance              {out['distance_m']:.1f} m (range {params.d_max_m:.0f} m)")
        print(f"mean received power   {out['rx_mean_dbm']:.2f} dBm "
              f"(fading std {out['rx_std_db']:.2f} dB)")
        print(f"BER at the mean       {out['ber_at_mean']:.3e}")
        print(f"drop at the mean      {out['drop_probability_at_mean']:.4f}")
    else:
        print(f"distance              {out['distance_m']:.1f} m: beyond the "
              f"{params.d_max_m:.0f} m range, nothing arrives")
    print(f"expected drop ({out['bytes']} B)  {out['drop_probability']:.4f}")
    if args.json:
        print(json.dumps(out))
    return 0
