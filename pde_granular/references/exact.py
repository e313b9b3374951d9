r"""The semi-discrete pressure exact in time: ``expm_multiply`` frame by frame.

Over one frame the finite-volume system of :func:`pde_granular.operators.laplacian_system`,
``dP/dt = A P + b`` with the channel held at ``p_in``, has the exact solution

.. math::

    \begin{pmatrix} P(t + Δt) \\ 1 \end{pmatrix}
    = \exp\left(Δt \begin{pmatrix} A & b \\ 0 & 0 \end{pmatrix}\right)
      \begin{pmatrix} P(t) \\ 1 \end{pmatrix},

which ``scipy.sparse.linalg.expm_multiply`` evaluates on the augmented operator without
forming the exponential. The solvers and benchmarks measure their time error against it:
it shares the spatial discretisation with them, not the time integration.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import expm_multiply

from ..geometry import HeleShawCell
from ..operators import laplacian_system

__all__ = ["exact_frames"]


def exact_frames(cell: HeleShawCell, p_in: float, diffusivity, masks, frame_interval: float,
                 initial=None) -> np.ndarray:
    """Pressure [Pa] at the end of every frame, exact in time (``expm_multiply``).

    Parameters
    ----------
    cell : HeleShawCell
        Grid of the semi-discretisation.
    p_in : float
        Injection overpressure [Pa], held on the channel and the inlet face; the outlet
        is at 0.
    diffusivity : float or array_like
        D [m²/s], as :func:`~pde_granular.operators.laplacian_system` takes it.
    masks : array_like of bool, shape (n, nx, ny)
        The channel of each frame, held at ``p_in`` from the frame's start.
    frame_interval : float
        Δt of each frame [s].
    initial : array_like, optional
        Pressure [Pa] at the start of the first frame (zero by default).

    Returns
    -------
    numpy.ndarray, shape (n, nx, ny)
    """
    P = np.zeros(cell.shape) if initial is None else np.array(initial, dtype=float)
    out = np.empty((len(masks),) + tuple(cell.shape))
    for k, mask in enumerate(masks):
        P[mask] = p_in
        A, b = laplacian_system(cell, mask, diffusivity, p_in, 0.0)
        n = A.shape[0]
        aug = sp.bmat([[A, sp.csr_matrix(b.reshape(-1, 1))], [sp.csr_matrix((1, n)), None]])
        vec = expm_multiply(aug.tocsr() * frame_interval, np.append(P.ravel(), 1.0))
        P = vec[:-1].reshape(cell.shape)
        P[mask] = p_in
        out[k] = P
    return out
