"""Hyper-parameters of a detector training run (:func:`sitl.vision.training.train`).

Apart from the training code so that ``albatross detector --help`` can show the defaults
without importing PyTorch; nothing of the flight package needs them.
"""

from __future__ import annotations

import msgspec

from companion.detector_config import CLASS_NAMES

__all__ = ["TrainConfig"]


class TrainConfig(msgspec.Struct, forbid_unknown_fields=True):
    """Hyper-parameters of a training run (the shipped weights used the defaults)."""

    iters: int = 15000
    #: Stop after this many iterations of the ``iters``-long schedule (None: run it all).
    stop_after: int | None = None
    batch: int = 12
    crop_w: int = 256
    crop_h: int = 192
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup: int = 200
    ema: float = 0.998
    p_object_crop: float = 0.75
    #: Share of crops that also get the strong photometric augmentation (gamma, gain
    #: 0.6-1.2, colour cast ±15 %, lower contrast, extra sensor noise): light unlike any
    #: shipped style's. 0 draws nothing extra from the generator.
    p_photometric: float = 0.0
    #: Largest rotation [°] of a crop's hue (uniform ±, on half the crops, the saturation
    #: scaled by 0.75-1.3 with it): sea and hull colours past the scene ranges' (0: none,
    #: as the shipped weights; draws nothing extra from the generator).
    hue_shift_deg: float = 0.0
    #: Weight of the target type's heatmap channel in the focal loss (1: like the others).
    target_weight: float = 1.0
    #: Chance that an object-centred crop is centred on a target-type vessel when the frame
    #: has one (0: any vessel, uniformly).
    p_target_crop: float = 0.0
    #: The type the search looks for (the scenario's ``vessels.target_type``), which
    #: ``target_weight`` and ``p_target_crop`` favour.
    target_type: str = "E"
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if self.target_type not in CLASS_NAMES:
            raise ValueError(f"TrainConfig.target_type = {self.target_type!r} is not one of "
                             f"{CLASS_NAMES}")

    @property
    def target_class(self) -> int:
        """The target type's class index (its heatmap channel)."""
        return CLASS_NAMES.index(self.target_type)
