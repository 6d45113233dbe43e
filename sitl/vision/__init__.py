"""The simulated camera and the detector's data: the renderer, the SITL cameras, the synthetic
dataset and the detector's training (inference lives in :mod:`companion.detector`)."""
