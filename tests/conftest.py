"""Shared fixtures: a headless plotting backend, one numba cache for the whole run and
the location of shared data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# Compiled `cache=True` functions go to one folder that every xdist worker and every
# subprocess of the run shares (and CI can keep between runs). It must be set before
# numba is imported: a function's cache location is fixed when it is decorated.
os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".numba_cache"))

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def shared_dir() -> Path:
    """The read-only shared folder beside the repository; skip when absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present on this machine")
    return SHARED


def growing_finger_masks(shape, n_frames, *, width_cells=2, seed=0):
    """Boolean masks ``[x, y]`` of fingers that grow from the inlet, one per frame.

    A main finger advances along the centre line and side branches split off at
    random, so each mask contains the previous one (the channel only grows).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    nx, ny = shape
    masks = np.zeros((n_frames,) + tuple(shape), dtype=bool)
    tips = [(0, ny // 2)]
    current = np.zeros(shape, dtype=bool)
    for k in range(n_frames):
        new_tips = []
        for i, j in tips:
            i2 = min(i + 1, nx - 2)
            j2 = int(np.clip(j + rng.integers(-1, 2), 0, ny - 1))
            current[i2, max(j2 - width_cells // 2, 0) : j2 + (width_cells + 1) // 2] = True
            new_tips.append((i2, j2))
            if rng.random() < 0.15 and len(tips) < 6:
                new_tips.append((i2, int(np.clip(j2 + rng.choice([-3, 3]), 0, ny - 1))))
        tips = new_tips
        masks[k] = current
    return masks


def storage_tolerance(name: str) -> float:
    """How far a stored value may lie from the computed one [the variable's units]:
    half a unit of the last decimal the file keeps (``io.schema``), 0 for full floats."""
    from pde_granular.io import schema

    for specs in (schema.DIC_VARIABLES, schema.STRAIN_VARIABLES, schema.STRAIN_RATE_VARIABLES,
                  schema.TRUTH_VARIABLES):
        spec = specs.get(name)
        if spec is not None and spec.least_significant_digit is not None:
            return 0.5 * 10.0 ** -spec.least_significant_digit
    return 0.0
