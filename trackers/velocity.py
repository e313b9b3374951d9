"""Feed a granular velocity field into a running pressure simulation.

The advection and compaction terms of eq:airevolution need the bead velocity on the
PDE grid. :class:`VelocityTracker` sets it at every frame from a callable, typically
:func:`dic_velocity_on_grid` applied to the newest DIC result, or the ground truth of
a virtual experiment.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from pde.trackers.base import InfoDict, TrackerBase
from scipy.interpolate import RegularGridInterpolator

from pde_granular.io.schema import subset_dims
from pde_granular.validation import check_positive

from ._base import frame_index

__all__ = ["VelocityTracker", "dic_velocity_on_grid"]


def dic_velocity_on_grid(result, cell) -> np.ndarray:
    """Interpolate a DIC velocity (``vx``, ``vy`` [m/s] on ``y, x`` in metres) onto the grid.

    Bilinear inside the DIC point cloud, nearest value beyond its edge (subsets cannot
    reach the walls); points that could not be correlated (NaN, e.g. in the channel)
    contribute zero velocity, which is also the velocity the PDE assumes in the
    channel where the rate is not evaluated.

    Returns
    -------
    numpy.ndarray, shape (2, nx, ny)
        Velocity components along x and y [m/s].
    """
    ydim, xdim = subset_dims(result)
    y = np.asarray(result[ydim], dtype=float)
    x = np.asarray(result[xdim], dtype=float)
    gx = np.clip(cell.x, x[0], x[-1])
    gy = np.clip(cell.y, y[0], y[-1])
    points = np.stack(np.meshgrid(gy, gx, indexing="xy"), axis=-1)  # (nx, ny, 2): (y, x)
    out = np.empty((2,) + cell.shape)
    for c, name in enumerate(("vx", "vy")):
        values = np.nan_to_num(np.asarray(result[name], dtype=float), nan=0.0)
        interp = RegularGridInterpolator((y, x), values, method="linear")
        out[c] = interp(points.reshape(-1, 2)).reshape(cell.shape)
    return out


class VelocityTracker(TrackerBase):
    """Set the PDE's granular velocity at every frame from ``velocity(k, t)``.

    Parameters
    ----------
    velocity : callable
        ``velocity(k, t) -> array (2, nx, ny)`` [m/s] or None (keep the last one).
    pde : PorePressurePDE
        Built with a ``velocity`` so that its rate has the transport terms.
    frame_interval : float
        [s]
    """


    def __init__(self, velocity: Callable | None = None, pde=None, frame_interval: float = 1e-3):
        self.frame_interval = check_positive("frame_interval", frame_interval)
        super().__init__(interrupts=self.frame_interval)
        self.velocity = velocity
        self.pde = pde
        self.updates = 0

    def initialize(self, field, info: InfoDict | None = None) -> float:
        if self.pde is None or self.velocity is None:
            raise ValueError("VelocityTracker needs `velocity` (a callable) and `pde`")
        return super().initialize(field, info)

    def handle(self, field, t: float) -> None:
        k = frame_index(t, self.frame_interval)
        v = self.velocity(k, t)
        if v is not None:
            self.pde.set_velocity(v)
            self.updates += 1
