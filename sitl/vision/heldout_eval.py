"""The detector's target call in light it never trained on: the test sets and their figures.

A search pays for a false target call with a detour and, confirmed, with the mission, so the
figure that matters out of the training light is the target type's precision beside its recall,
and which types are called the target. :func:`evaluation_sets` gives one seeded test set per
held-out style (``sitl/vision/styles/heldout/``: no training, with fixed styles or with random
scenes, ever draws them) and one of the shipped training styles; :func:`target_figures` reads
the target's recall and precision, and who is called the target, from a set's confusion matrix
(:func:`sitl.vision.training.summarise`'s: rows predicted, columns true, the last of each
background). ``bench/detector_heldout.py`` runs them.

Torch-free, like the rest of the evaluation's arithmetic that needs no network.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec

from companion.detector_config import CLASS_NAMES
from sitl.vision.renderer import SceneStyle, heldout_styles, shipped_styles

__all__ = [
    "EvalSet",
    "HELDOUT_SEED",
    "HELDOUT_FRAMES",
    "SHIPPED_SEED",
    "SHIPPED_FRAMES",
    "ACCEPT",
    "TRAINING_DATA_SEED",
    "evaluation_sets",
    "target_figures",
]

#: The seed of the training data the shipped weights learnt from (``albatross detector train
#: --data-seed``'s default): test frames are ``default_rng([seed, i])``, so any other seed
#: gives frames no training saw.
TRAINING_DATA_SEED = 1
#: Held-out test sets: this many frames of each held-out style, of a seed used nowhere else.
#: The same seed for every held-out style gives the same views (poses, vessels) under each
#: light, so their figures compare the light alone.
HELDOUT_SEED = 8191
HELDOUT_FRAMES = 300
#: The shipped styles' test set: the very frames ``albatross detector eval`` records
#: (``docs/detector.md``, 2000 frames of seed 12345).
SHIPPED_SEED = 12345
SHIPPED_FRAMES = 2000
#: What the target call must reach, (recall, precision) of the target type at the operating
#: score: in light never trained on, and on the shipped styles' test set.
ACCEPT = {"heldout": (0.98, 0.95), "shipped": (0.99, 0.98)}


class EvalSet(msgspec.Struct, frozen=True):
    """A seeded test set: ``n`` frames of ``seed`` under ``styles``; ``kind`` is ``heldout``
    or ``shipped`` (which of :data:`ACCEPT`'s bounds it is held to)."""

    name: str
    kind: str
    styles: list[SceneStyle]
    n: int
    seed: int


def evaluation_sets(n_heldout: int = HELDOUT_FRAMES, heldout_seed: int = HELDOUT_SEED,
                    n_shipped: int = SHIPPED_FRAMES, shipped_seed: int = SHIPPED_SEED
                    ) -> list[EvalSet]:
    """One set per held-out style, then the shipped training styles' (left out when
    ``n_shipped`` is 0). A seed of the training data is refused: its frames are trained on."""
    for seed, what in ((heldout_seed, "held-out"), (shipped_seed, "shipped-style")):
        if seed == TRAINING_DATA_SEED:
            raise ValueError(f"the {what} test seed {seed} is the training data's: its frames "
                             "were trained on")
    sets = [EvalSet(s.name, "heldout", [s], n_heldout, heldout_seed) for s in heldout_styles()]
    if n_shipped > 0:
        sets.append(EvalSet("shipped styles", "shipped", shipped_styles(), n_shipped,
                            shipped_seed))
    return sets


def target_figures(confusion: Sequence[Sequence[int]], target: str = "E") -> dict:
    """The target type's figures from an 8 × 8 confusion matrix (rows predicted, columns true,
    index 7 = background).

    Returns ``recall`` (the target's boxes called the target), ``precision`` (calls of the
    target that are one; NaN with none), ``n_true``, ``n_called``, ``called_target`` (per true
    type and ``bg``: how many of the target calls it made) and ``false_target_share`` (per
    other type: the share of its boxes called the target; NaN for a type absent from the set).
    """
    labels = [*CLASS_NAMES, "bg"]
    if len(confusion) != len(labels) or any(len(r) != len(labels) for r in confusion):
        raise ValueError(f"confusion must be {len(labels)} x {len(labels)} (7 types and "
                         "background)")
    t = CLASS_NAMES.index(target)
    row = [int(x) for x in confusion[t]]
    cols = [sum(int(r[j]) for r in confusion) for j in range(len(labels))]
    hit, called = row[t], sum(row)
    share = {c: (row[j] / cols[j] if cols[j] else float("nan"))
             for j, c in enumerate(CLASS_NAMES) if j != t}
    return {"recall": hit / cols[t] if cols[t] else float("nan"),
            "precision": hit / called if called else float("nan"),
            "n_true": cols[t], "n_called": called,
            "called_target": dict(zip(labels, row, strict=True)),
            "false_target_share": share}
