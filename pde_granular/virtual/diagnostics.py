r"""Measurements on a forward run, for calibration against the paper.

These read a :class:`~pde_granular.virtual.experiment.VirtualExperiment` (or its
truth file) and measure what the model did, independently of the rule that made it:
the growth law is recovered from the stored channel masks and pressures, not from
the growth code's own bookkeeping.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .growth import grid_gradient, interface_cells
from .truth_pressure import TruthPressure

__all__ = ["measured_growth_law", "fit_growth_law", "pressure_physics_budget",
           "divergence_at_dic_scale"]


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


def _block_mean(field, factor: int) -> np.ndarray:
    f = np.array(field, dtype=float)  # a copy: the steppers' pressure is a live array
    if factor == 1:
        return f
    nx, ny = f.shape[-2:]
    return f.reshape(f.shape[:-2] + (nx // factor, factor, ny // factor, factor)).mean(axis=(-3, -1))


def pressure_physics_budget(experiment, *, factor: int | None = None,
                            keep_rigid: bool = False) -> dict:
    r"""How far the truth pressure is from the physics a rigid-medium analysis solves.

    The analysis of the paper (eq:C-N) solves plain diffusion with one porosity for
    the whole packing and no bead motion. The truth pressure of the forward model has
    two things more: the transport terms of eq:airevolution (advection and the
    absolute-pressure compaction source ``−(p + P0)/φ ∇·v_g``) and a porosity *field*
    ``φ = 1 − ρ_s`` in the conductance of eq:diffconst. This replays the truth's own
    integrator (:class:`~.truth_pressure.TruthPressure`, same grid, channels and
    sub-steps) twice:

    - without the transport terms, with the truth's porosity field;
    - without the transport terms, with the frame's mean porosity of the packing
      (the analysis's physics, on the truth's finer grid and channels).

    The differences are errors no analysis of the images without the bead motion can
    avoid, whatever its grid or segmentation.

    Parameters
    ----------
    experiment : VirtualExperiment
        A finished forward run (in memory or reopened from its truth file).
    factor : int, optional
        Average ``factor × factor`` blocks of the forward grid before comparing (the
        analysis grid); default the run's ``refinement``.
    keep_rigid : bool
        Also return the mean-porosity replay, block-averaged, as ``rigid_pressure``
        [Pa] (n_frames, nx / factor, ny / factor); frame 0 is the truth's.

    Returns
    -------
    dict
        ``transport_rms``, ``transport_max``: truth against the replay without
        transport; ``porosity_field_rms``, ``porosity_field_max``: that replay against
        the one with the mean porosity; ``rigid_rms``, ``rigid_max``: truth against the
        mean-porosity replay. All relative to ``p_in``, over every cell of every frame
        after frame 0 (channel cells, at ``p_in`` in both, count as 0, as in the run
        summary's error against the truth); ``*_per_frame`` hold each frame's RMS.
    """
    p_in = float(experiment.parameters["p_in"])
    dt = float(experiment.parameters["frame_interval"])
    substeps = int(experiment.parameters.get("pressure_substeps", 4))
    factor = int(experiment.refinement if factor is None else factor)
    cell = experiment.cell
    masks = np.asarray(experiment.channel_masks, dtype=bool)
    if experiment.pressure is None or experiment.solid_fraction is None:
        raise ValueError(
            f"the virtual experiment in {experiment.output_dir} holds no grid fields "
            "(run or reopened with keep_fields=False); reopen it with "
            "load_virtual_experiment(output_dir) to replay its pressure")
    rho = np.asarray(experiment.solid_fraction, dtype=float)
    truth = np.asarray(experiment.pressure, dtype=float)
    field = TruthPressure(cell.shape, cell.spacings, p_in, substeps=substeps)
    uniform = TruthPressure(cell.shape, cell.spacings, p_in, substeps=substeps)
    n = masks.shape[0]
    diffs = {"transport": [], "porosity_field": [], "rigid": []}
    rigid = [_block_mean(truth[0], factor)] if keep_rigid else None
    for k in range(1, n):
        old = masks[k - 1]
        # the frame from k − 1 to k runs with the channel and solid fraction of k − 1
        phi = np.where(old, 1.0, 1.0 - rho[k - 1])
        mean_phi = float(phi[~old].mean()) if (~old).any() else 1.0
        field.advance(dt, phi)
        # the channel keeps φ = 1 as in the truth: its conductance then puts p_in on
        # the channel cells' faces (the harmonic mean is twice the packing's)
        uniform.advance(dt, np.where(old, 1.0, mean_phi))
        field.set_channel_mask(masks[k])
        uniform.set_channel_mask(masks[k])
        a, b, c = (_block_mean(x, factor) for x in (truth[k], field.pressure, uniform.pressure))
        diffs["transport"].append(np.abs(a - b) / p_in)
        diffs["porosity_field"].append(np.abs(b - c) / p_in)
        diffs["rigid"].append(np.abs(a - c) / p_in)
        if rigid is not None:
            rigid.append(c)
    out: dict = {"factor": factor}
    if rigid is not None:
        out["rigid_pressure"] = np.asarray(rigid)
    for name, frames in diffs.items():
        e = np.asarray(frames)
        out[f"{name}_rms"] = float(np.sqrt(np.mean(e**2))) if e.size else 0.0
        out[f"{name}_max"] = float(e.max()) if e.size else 0.0
        out[f"{name}_rms_per_frame"] = np.sqrt(np.mean(e**2, axis=(1, 2))) if e.size else e
    return out


def divergence_at_dic_scale(velocity, channel_mask, spacing: float, scale: float = 0.014):
    """``∇·v`` [1/s] of the bead velocity averaged over a DIC subset, where one could
    be correlated.

    The velocity is averaged over ``scale`` × ``scale`` (the paper's 20 px subsets at
    0.7 mm/px: 14 mm) and differenced centrally. A DIC subset that covers part of the
    channel is not correlated (the channel looks different in every frame), so the
    values are those of the cells whose window, and their four neighbours' windows,
    hold no channel cell and lie inside the cell; averaging the channel's zeros in
    would put a jump of ``|v|`` over one window into every wall of the channel.

    Parameters
    ----------
    velocity : array_like, shape (2, nx, ny)
        Bead velocity [m/s]; NaN (the channel) counts as 0 before the mask applies.
    channel_mask : array_like of bool, shape (nx, ny)
    spacing : float
        Grid spacing [m] (square cells).
    scale : float
        Subset size [m].

    Returns
    -------
    numpy.ndarray
        The divergence at those cells (1-D) [1/s].
    """
    v = np.nan_to_num(np.asarray(velocity, dtype=float))
    packing = ~np.asarray(channel_mask, dtype=bool)
    window = max(1, int(round(scale / spacing)))
    vs = [ndimage.uniform_filter(c * packing, window, mode="nearest") for c in v]
    div = np.gradient(vs[0], spacing, axis=0) + np.gradient(vs[1], spacing, axis=1)
    # beyond the walls there is no image either: a subset must lie inside the cell
    clear = ndimage.minimum_filter(packing.astype(np.uint8), window + 2, mode="constant",
                                   cval=0) > 0
    return div[clear]
