"""A cheap synthetic channel sequence: fingers that grow from the inlet.

Used by the pressure-only default scene and by tests that need many changing masks
without running the full virtual experiment.
"""

from __future__ import annotations

import numpy as np

__all__ = ["growing_finger_masks"]


def growing_finger_masks(
    shape: tuple[int, int],
    n_frames: int,
    *,
    advance: float = 1.0,
    width_cells: int = 2,
    branching: float = 0.15,
    max_fingers: int = 6,
    seed: int = 0,
) -> np.ndarray:
    """Boolean channel masks ``[x, y]`` of fingers growing from the inlet face.

    A main finger starts at the centre of the inlet and advances ``advance`` cells per
    frame along x with a random lateral wander; side fingers split off with
    probability ``branching`` per finger and frame. Every mask contains the previous
    one (the channel only grows) and stays connected to the inlet.

    Parameters
    ----------
    shape : (nx, ny)
        Grid shape.
    n_frames : int
        Number of masks.
    advance : float
        Mean advance of each tip per frame [cells].
    width_cells : int
        Finger width [cells].
    branching : float
        Probability that a finger splits in a frame.
    max_fingers : int
        Upper bound on the number of tips.
    seed : int
        Seed of the random generator.

    Returns
    -------
    numpy.ndarray of bool, shape (n_frames, nx, ny)
    """
    nx, ny = (int(s) for s in shape)
    if n_frames < 1:
        raise ValueError(f"`n_frames` must be at least 1, got {n_frames}")
    rng = np.random.default_rng(seed)
    masks = np.zeros((n_frames, nx, ny), dtype=bool)
    current = np.zeros((nx, ny), dtype=bool)
    tips = [(0.0, ny // 2)]
    half = width_cells // 2
    for k in range(n_frames):
        new_tips = []
        for x, j in tips:
            x2 = min(x + advance * rng.uniform(0.5, 1.5), nx - 2.0)
            j2 = int(np.clip(j + rng.integers(-1, 2), 0, ny - 1))
            # fill the path from the old to the new tip so the finger stays connected
            for i in range(int(x), int(x2) + 1):
                current[i, max(j - half, 0) : j + width_cells - half] = True
                current[i, max(j2 - half, 0) : j2 + width_cells - half] = True
            new_tips.append((x2, j2))
            if rng.random() < branching and len(tips) < max_fingers:
                side = int(np.clip(j2 + rng.choice([-3, 3]), 0, ny - 1))
                current[int(x2), min(j2, side) : max(j2, side) + 1] = True
                new_tips.append((x2, side))
        tips = new_tips
        masks[k] = current
    return masks
