r"""Measurements on a forward run, for calibration against the paper.

These read a :class:`~pde_granular.virtual.experiment.VirtualExperiment` (or its
truth file) and measure what the model did, independently of the rule that made it:
the growth law is recovered from the stored channel masks and pressures, not from
the growth code's own bookkeeping.
"""

from __future__ import annotations

import numpy as np

from .growth import grid_gradient, interface_cells

__all__ = ["measured_growth_law", "fit_growth_law"]


def measured_growth_law(masks, pressure, spacing, p_in: float, frame_interval: float, *,
                        min_frames: int = 3, threshold=None, mobility=None,
                        solid_fraction=None, open_fraction: float = 0.0):
    """Interface speed against the pressure gradient, measured cell by cell.

    A cell that spends ``T`` on the interface before it is invaded advanced the
    interface by one cell size ``Δx`` in that time, so its mean speed is ``Δx/T``.
    Its gradient is the mean over those frames of ``|∇P|`` (channel at ``p_in``) from
    the stored pressure. Only cells invaded through their own interface time are
    used (``T ≥ min_frames`` frames), so the frame quantisation of ``T`` stays small.

    Parameters
    ----------
    masks : array_like of bool, shape (n_frames, nx, ny)
        Channel of every frame.
    pressure : array_like, shape (n_frames, nx, ny)
        Stored pressure of every frame [Pa].
    spacing : float
        Grid spacing [m] (square cells).
    p_in : float
        Injection overpressure [Pa].
    frame_interval : float
        Frame time [s].
    min_frames : int
        Shortest interface time used [frames].
    threshold : array_like, shape (nx, ny), optional
        ``∇P_c`` [Pa/m]; with it, each cell also gets the time integral of its
        excess gradient ``∫ r(t) (|∇P| − ∇P_c)₊ dt`` [Pa s/m] (key ``excess_time``),
        where ``r`` is ``mobility`` relative to its largest value (a ramp).
    mobility : array_like, shape (n_frames,), optional
        Mobility of each frame [m²/(Pa s)]; default constant.
    solid_fraction : array_like, shape (n_frames, nx, ny), optional
        With ``open_fraction``: cells whose solid fraction had fallen below it before
        they opened were emptied by the bead flow, not invaded by the interface law,
        and are left out.
    open_fraction : float
        See ``solid_fraction``.

    Returns
    -------
    dict
        ``cells`` (flat indices), ``speed`` [m/s], ``gradient`` [Pa/m], ``frames``,
        and ``excess_time`` when ``threshold`` is given. The A3 law says
        ``α_B · excess_time = Δx`` for every invaded cell, so
        ``Δx / excess_time`` measures ``α_B`` back.
    """
    masks = np.asarray(masks, dtype=bool)
    n = masks.shape[0]
    shape = masks.shape[1:]
    start = np.full(shape, -1)
    grad_sum = np.zeros(shape)
    count = np.zeros(shape, dtype=int)
    excess = np.zeros(shape)
    thr = None if threshold is None else np.asarray(threshold, dtype=float)
    ramp = np.ones(n) if mobility is None else np.asarray(mobility, float) / max(
        float(np.max(mobility)), 1e-300)
    out_cells, out_speed, out_grad, out_frames, out_excess = [], [], [], [], []
    for k in range(n - 1):
        itf = interface_cells(masks[k])
        newly = itf & (start < 0)
        start[newly] = k
        gx, gy = grid_gradient(pressure[k], spacing, p_in, 0.0, masks[k])
        g = np.hypot(gx, gy)
        grad_sum[itf] += g[itf]
        count[itf] += 1
        if thr is not None:
            # the growth of frame k + 1 runs with that frame's mobility
            excess[itf] += ramp[k + 1] * np.clip(g[itf] - thr[itf], 0, None) * frame_interval
        invaded = masks[k + 1] & ~masks[k]
        use = invaded & (count >= min_frames)
        if solid_fraction is not None and open_fraction > 0:
            use &= np.asarray(solid_fraction[k]) >= open_fraction
        if use.any():
            idx = np.flatnonzero(use.ravel())
            out_cells.append(idx)
            out_frames.append(count.ravel()[idx])
            out_speed.append(spacing / (count.ravel()[idx] * frame_interval))
            out_grad.append(grad_sum.ravel()[idx] / count.ravel()[idx])
            out_excess.append(excess.ravel()[idx])
    cat = (lambda a: np.concatenate(a) if a else np.zeros(0))
    out = {"cells": cat(out_cells).astype(int), "speed": cat(out_speed),
           "gradient": cat(out_grad), "frames": cat(out_frames), "spacing": float(spacing)}
    if thr is not None:
        out["excess_time"] = cat(out_excess)
    return out


def fit_growth_law(measured: dict, threshold) -> dict:
    """Fit ``v = α (|∇P| − ∇P_c)`` and the effective exponent of the measured law.

    Parameters
    ----------
    measured : dict
        From :func:`measured_growth_law`.
    threshold : array_like, shape (nx, ny)
        The model's threshold field ``∇P_c`` [Pa/m] (the law put in).

    Returns
    -------
    dict
        ``mobility`` (slope through the origin of speed on excess gradient,
        m²/(Pa s)), ``r2`` of that fit, ``n`` cells, and ``eta_apparent``: the
        log-log slope of speed on gradient without the thresholds (what a DBM fit
        would report).
    """
    thr = np.asarray(threshold, dtype=float).ravel()[measured["cells"]]
    v = measured["speed"]
    g = measured["gradient"]
    excess = g - thr
    ok = excess > 0
    if ok.sum() < 3:
        return {"mobility": float("nan"), "r2": float("nan"), "n": int(ok.sum()),
                "eta_apparent": float("nan")}
    x, y = excess[ok], v[ok]
    slope = float(x @ y / (x @ x))
    r2 = 1.0 - float(np.sum((y - slope * x) ** 2) / np.sum((y - y.mean()) ** 2))
    eta = float(np.polyfit(np.log(g[ok]), np.log(v[ok]), 1)[0])
    out = {"mobility": slope, "r2": r2, "n": int(ok.sum()), "eta_apparent": eta}
    if "excess_time" in measured:
        e = measured["excess_time"]
        good = e > 0
        # α_B = Δx / ∫ (|∇P| − ∇P_c)₊ dt, cell by cell
        est = measured["spacing"] / e[good] if good.any() else np.zeros(0)
        out["mobility_from_excess_time"] = float(np.median(est)) if est.size else float("nan")
        out["mobility_from_excess_time_iqr"] = (
            [float(q) for q in np.percentile(est, [25, 75])] if est.size else [])
    return out
