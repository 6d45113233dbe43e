"""What the detector's users need without PyTorch: class names, file locations, the flight
envelope and the measured footprint (the ground station, the planners and the command line
import this; :mod:`companion.detector` holds the network). Training's hyper-parameters are
not flight code: :mod:`sitl.vision.train_config`."""

from __future__ import annotations

from pathlib import Path

import msgspec

from albatross.config import load_toml

__all__ = ["CLASS_NAMES", "STRIDE", "DEFAULT_RATE_HZ", "MAX_RANGE_M", "MAX_ROLL_DEG",
           "TRAINED_FRAME_WIDTH", "WEIGHTS_FILE", "ONNX_FILE", "FOOTPRINT_FILE", "Footprint",
           "load_footprint"]

CLASS_NAMES: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G")
STRIDE = 8
WEIGHTS_FILE = Path(__file__).with_name("weights") / "detector.pt"
#: The same weights exported to ONNX (``albatross detector export``), for ONNX Runtime.
ONNX_FILE = WEIGHTS_FILE.with_suffix(".onnx")
FOOTPRINT_FILE = Path(__file__).with_name("weights") / "footprint.toml"
#: Detector runs per second per fixed-wing. One pass over a vessel then gives the ground
#: station twice the frames it confirms on: on 50 seeded informed searches 2 Hz found the
#: target in 92 % (1 Hz: 82 %), docs/results.md. The detector takes ~25 ms a frame on a core.
DEFAULT_RATE_HZ = 2.0
#: Where the detector's calls are trusted in flight (``bench/detector_envelope.py``, 3000
#: frames). It was trained on views banked up to 30° with vessels within 420 m slant range.
#: Within 400 m a tug (F) is called the target (E) in 0.5 % of frames up to 30° of bank,
#: 1.0 % at 30-45° and 3.4 % beyond 45°, where the target's own recall falls to 92 %; beyond
#: 400 m in 9.5-22 % of frames, whatever the bank. Successive frames of one vessel look alike,
#: so such calls come in runs: on search layout 70 three of them, banked 50-53° at 350-390 m,
#: confirmed a tug as the target. Detections further than MAX_RANGE_M are dropped; those
#: from frames banked beyond MAX_ROLL_DEG are marked ``banked``, and the ground station does
#: not confirm a target on such frames alone. (Not taking those frames at all cost parallel
#: lines its take-off detections: 10 of 45 layouts later, one lost.)
MAX_RANGE_M = 400.0
MAX_ROLL_DEG = 45.0
#: Width [px] of the frames the detector was trained on (640 × 360 renders of the nose
#: camera): a vessel at a given range has the apparent size it learned only in frames of
#: about this width, and a frame of twice the width costs four times the work.
TRAINED_FRAME_WIDTH = 640


class Footprint(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Measured effective camera+detector footprint (what search planners space lanes by).

    A rectangle centred on the ground track, ``width_m`` across it and ``length_m`` along it,
    starting ``near_m`` ahead of the aircraft, inside which the single-frame probability of
    detecting the target is at least ``p_min``, measured at ``height_m`` in level flight.
    """

    width_m: float
    length_m: float
    near_m: float
    p_min: float
    height_m: float
    mean_pd_inside: float = float("nan")
    note: str = ""


def load_footprint(path: str | Path = FOOTPRINT_FILE) -> Footprint:
    """Read the footprint TOML written by ``albatross detector footprint``."""
    return load_toml(path, Footprint)
