"""How likely each radar candidate is to be the target: a small Bayesian model of its returns.

The radar cannot identify a vessel, but its returns say something about the hull: a longer
hull is painted on more revolutions (the radar's own P_d(L) = min(0.98, 1 − (1 − p_d)^(L /
L_ref)), its specification in the scenario's ``radar``), and, painted at a point anywhere
along it, spreads its returns along its axis by L²/12 beyond the measurement noise. With the
vessel types' hull lengths (``vessel_sizes.toml``: what the station knows of the types
beforehand, not the truth of a layout) each candidate i and type T get the likelihood

    ℓ_i(T) = Bin(k_i; N_i, P_d(L_T)) · Π_j N(a_ij; 0, n_i + q + L_T²/12),

k_i of the map's N_i revolutions having painted it, a_ij its returns' residuals along the
hull axis (their mean square ``Candidate.along_m2`` over ``n_along`` returns), n_i their mean
measurement variance along it and q = 16 m² the track's own error (a constant-velocity fit
of a vessel whose heading wanders; on the default scenario's simulated radar the spread of
the smallest hulls exceeds the noise by that much).

The prior is the scenario's: one vessel of the target's type (``vessels.target_type``) and
``vessels.n_others`` others, their types drawn uniformly from the remaining letters. A
candidate that is not the target is some other type, ℓ_i(other) = mean over those types of
ℓ_i(T). With exactly one target among the candidates (the candidates are taken to be the
vessels: a missed vessel or a false candidate is outside the model), the posterior is

    p_i = P(i is the target | all returns) ∝ ℓ_i(target) / ℓ_i(other),

the per-candidate prior odds 1 : n_others cancelling in the normalisation. A candidate
without returns' statistics (a hand-made one) has ℓ = 1 under every type: with none, the
probabilities are equal.

Cameras' identifications update it (:func:`identified`): a candidate identified as another
vessel has p = 0, the rest are renormalised.

Pure functions; no I/O but :func:`load_vessel_sizes`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np

from albatross.config import Check, ConfigError, load_toml
from albatross.scenario import TYPE_LETTERS, Radar, Scenario
from groundstation.candidates import Candidate

__all__ = ["SIZES_FILE", "TRACK_VAR_M2", "load_vessel_sizes", "detection_probability",
           "type_log_likelihoods", "target_probabilities", "identified"]

SIZES_FILE = Path(__file__).with_name("vessel_sizes.toml")
#: q: the track's own error along the hull axis [m²] (see the module docstring)
TRACK_VAR_M2 = 16.0


class _Size(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    name: str = ""
    length_m: Annotated[float, Check(0.1, 1000.0)] = 10.0


def load_vessel_sizes(path: str | Path = SIZES_FILE) -> dict[str, float]:
    """Hull length [m] per vessel type letter, from the station's file (every letter A-G).

    Raises
    ------
    ConfigError
        A letter missing or unknown, an unknown key or a length out of range, naming the
        file and the key.
    """
    table = load_toml(path, dict[str, _Size])
    for letter in table:
        if letter not in TYPE_LETTERS:
            raise ConfigError(f"{path}: `{letter}` is not a vessel type letter A-G")
    missing = [k for k in TYPE_LETTERS if k not in table]
    if missing:
        raise ConfigError(f"{path}: vessel types {missing} missing")
    return {k: float(table[k].length_m) for k in TYPE_LETTERS}


_SIZES: dict[str, float] | None = None


def _default_sizes() -> dict[str, float]:
    global _SIZES
    if _SIZES is None:
        _SIZES = load_vessel_sizes()
    return _SIZES


def detection_probability(length_m: float, radar: Radar) -> float:
    """The radar's P_d of a hull ``length_m`` long, per revolution (its specification)."""
    return min(0.98, 1.0 - (1.0 - radar.p_detect) ** (length_m / radar.reference_length_m))


def type_log_likelihoods(c: Candidate, lengths: Mapping[str, float], radar: Radar
                         ) -> dict[str, float]:
    """log ℓ(T) of candidate ``c``'s returns per type T of ``lengths`` (module docstring)."""
    out = {}
    k, n_rev = c.revolutions, c.map_revolutions
    for letter, length in lengths.items():
        ll = 0.0
        if n_rev > 0:
            pd = min(max(detection_probability(length, radar), 1e-6), 1 - 1e-6)
            ll += k * math.log(pd) + max(n_rev - k, 0) * math.log1p(-pd)
        if c.n_along > 0 and math.isfinite(c.along_m2):
            var = max(c.along_noise_m2, 0.0) + TRACK_VAR_M2 + length**2 / 12.0
            ll += -0.5 * c.n_along * (math.log(2 * math.pi * var) + c.along_m2 / var)
        out[letter] = ll
    return out


def _logmeanexp(x: Sequence[float]) -> float:
    m = max(x)
    return m + math.log(sum(math.exp(v - m) for v in x) / len(x))


def target_probabilities(cands: Sequence[Candidate], scenario: Scenario,
                         lengths: Mapping[str, float] | None = None) -> np.ndarray:
    """P(candidate i is the target), for each of ``cands`` (summing to 1; empty for none).

    ``lengths``: hull length per type (default: :data:`SIZES_FILE`); the target's type, the
    others' and the radar's P_d come from ``scenario`` (module docstring).
    """
    sizes = dict(_default_sizes() if lengths is None else lengths)
    target = scenario.vessels.target_type
    if target not in sizes:
        raise ValueError(f"no hull length for the target's type {target!r}")
    others = [t for t in sizes if t != target]
    log_odds = []
    for c in cands:
        ll = type_log_likelihoods(c, sizes, scenario.radar)
        other = _logmeanexp([ll[t] for t in others]) if others else -math.inf
        log_odds.append(ll[target] - other)
    if not log_odds:
        return np.zeros(0)
    lo = np.array(log_odds, float)
    if not np.isfinite(lo).any():
        lo = np.zeros(len(lo))
    w = np.exp(lo - lo[np.isfinite(lo)].max())
    w[~np.isfinite(w)] = 0.0
    return w / w.sum()


def identified(p: np.ndarray, k: int | Sequence[int]) -> np.ndarray:
    """The probabilities ``p`` once candidate(s) ``k`` are identified as other vessels: theirs
    0, the rest renormalised to sum 1 (all zero if none is left: the target is not among
    the candidates)."""
    out = np.array(p, float, copy=True).reshape(-1)
    out[np.atleast_1d(np.asarray(k, int))] = 0.0
    total = out.sum()
    return out / total if total > 0 else np.zeros_like(out)
