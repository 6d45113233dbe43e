"""Fixtures shared by the test modules.

The suite has three kinds of test, chosen by marker (declared in ``pyproject.toml``):

* unit tests (no marker): pure code, or a few rendered frames; ``pytest -m "not sitl and not
  acceptance"`` runs them alone, in a few minutes on a 2-core laptop;
* ``sitl``: flies the real JSBSim SITL (or runs the processes that do);
* ``acceptance``: the heavy checks of a figure the project reports (the shipped detector's
  accuracy on hundreds of frames), and slow end-to-end ones (the search client waiting out
  its timeouts).

``make test`` (plain ``pytest``) runs all three.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.vision.dataset import prune_frame_cache


@pytest.fixture(scope="session")
def frame_cache(pytestconfig: pytest.Config, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where rendered frames are kept across tests and across runs, for
    :func:`sitl.vision.dataset.cached_frames` (``albatross detector eval --cache``).

    It lies in pytest's cache directory (``.pytest_cache``, which ``make clean`` removes), or
    in a temporary one when the cache plugin is off (``-p no:cacheprovider``). Frames that an
    older renderer wrote are deleted at the start of the session: their key can never match
    again, and 450 frames take about 200 MB.
    """
    cache = getattr(pytestconfig, "cache", None)
    root = (cache.mkdir("albatross-frames") if cache is not None
            else tmp_path_factory.mktemp("albatross-frames"))
    prune_frame_cache(root)
    return root
