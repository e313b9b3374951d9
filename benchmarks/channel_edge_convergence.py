"""Pressure error next to the channel: where the channel edge carries ``p_in``.

A static rectangular finger from the inlet (edges not aligned with any coarse grid)
is held at ``p_in``; the packing starts at zero. The pressure after ``t`` on coarse
grids is compared with a converged reference on a grid whose faces follow the
finger's edges exactly (so its channel is the finger itself), for three places of the
Dirichlet value (eq:channeledge in :mod:`pde_granular.operators`):

* ``centre``: ``p_in`` at the channel cells' centres (θ = 1, the former rule);
* ``face``: on the channel cells' faces (θ = 1/2, the default);
* ``sub-cell``: at the edge's distance measured on an image of the finger at the
  reference resolution (:func:`~pde_granular.operators.channel_edge_fractions`).

Errors are relative to ``p_in``: the maximum and the RMS over the packing (the free
cells of the coarse grid), and the maximum over the cells farther than 1.5 cells
from the finger's two re-entrant corners (the tip corners), where any scheme
converges slowly. Both time integrations are exact to 1e-10 (exponential solver);
the reference's own error is estimated from the reference grid and one twice as
coarse.

Run: ``python benchmarks/channel_edge_convergence.py`` (about a minute on one core);
writes ``benchmarks/results/channel_edge_convergence.json``.

``--run RUN_FOLDER`` measures the same on the channel of a run instead (the default
run's: ``--run /work/final`` or any ``pde_granular.app.cli run`` output with the
virtual camera's frames): the first ``--frames`` frames (20, those of the summary's
estimate) are segmented as the run segments them, and their channel, held at ``p_in``
from each frame on with the run's diffusivity of that frame, is solved

* on the image's own pixel grid (1 mm): the channel there is the image, pixel by
  pixel, with its edges on the cell faces: the converged reference of the image
  channel, integrated by the paper's Crank–Nicolson scheme (sparse LU, one
  backward-Euler start after each mask change, steps of ``--dt``), not by the
  run's exponential solver; its time error is measured by halving the step over
  the first frames;
* on 5 mm and 2 mm grids (the default and the paper's), by the run's path (grid masks
  and edge distances from the image, the exponential solver at the default
  tolerance 1e-3), for three rules: ``face`` (θ = 1/2), ``sub-cell, inlet on its
  face`` (the edges measured on the image, but ``p_in`` of the inlet on the face
  x = 0: the rule before a channel lining the inlet was read) and ``sub-cell`` (the
  edges and the inlet's lining measured on the image);
* and, on 5 mm, :func:`cut_prototype`: a rule the package does not have (segments
  between two free cells cut by channel pixels as well), to show what the remaining
  maximum is made of.

Errors at ``t_k`` before frame k's mask acts, over the packing of frames 1 … n−1
(regions of :func:`pde_granular.references.grid_error.error_regions`: RMS, maximum
beyond one cell from the re-entrant corners, maximum at the corners, maximum next to
the cells invaded at the last frame). The corners are those of the grid's mask and
those of the image's channel (a pixel standing out of the edge has two: where a cell
holds an even number of pixels they can be cell centres). The reference is read at
the coarse centres exactly (:func:`at_centres`): a centre on a reference vertex that
touches a reference channel cell lies on the reference's channel edge and reads
``p_in``; elsewhere the mean of the cells around it. ``--check-reference N`` solves
the first N frames once more on a grid twice as fine as the pixels and reports how
far the reference is from it at the coarse centres (read both ways); with N equal to
``--frames`` the package's rule is measured against that finer reference, and against
the two references extrapolated to zero spacing, as well (the README's last columns:
``--run RUN --check-reference 20``). Writes
``benchmarks/results/channel_edge_default_run.json``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pde_granular import HeleShawCell, PorePressurePDE
from pde_granular.operators import channel_edge_fractions

LENGTH, WIDTH = 0.1, 0.05  # m
TIP, Y_LO, Y_HI = 43.5e-3, 18.5e-3, 31.5e-3  # m: finger x < TIP, Y_LO < y < Y_HI
D, P_IN = 0.32, 1.0
REF_SPACING = 0.25e-3  # m; the finger's edges lie on its faces
SCHEMES = ("centre", "face", "sub-cell")


def finger_image(spacing: float) -> np.ndarray:
    """The finger drawn at ``spacing`` per pixel, ``[row, col] = [y, x]``."""
    rows, cols = int(round(WIDTH / spacing)), int(round(LENGTH / spacing))
    x = (np.arange(cols) + 0.5) * spacing
    y = (np.arange(rows) + 0.5) * spacing
    return (x[None, :] < TIP) & (y[:, None] > Y_LO) & (y[:, None] < Y_HI)


def solve(spacing: float, scheme: str, t: float, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pressure [p_in] after ``t`` on a grid of ``spacing``, and its channel mask."""
    cell = HeleShawCell(length=LENGTH, width=WIDTH, spacing=spacing, pixel_size=REF_SPACING)
    mask = cell.mask_from_image(image)
    theta = {"centre": 1.0, "face": None,
             "sub-cell": channel_edge_fractions(cell, mask, image)}[scheme]
    eq = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=theta)
    state = eq.initial_state()
    out = eq.solve(state, t_range=t, solver="exponential", tolerance=1e-10, tracker=None)
    return out.data.copy(), mask


def restrict(fine: np.ndarray, fine_spacing: float, spacing: float) -> np.ndarray:
    """Bilinear value of a fine field at the centres of a grid of ``spacing``."""
    from scipy.interpolate import RegularGridInterpolator

    xf = (np.arange(fine.shape[0]) + 0.5) * fine_spacing
    yf = (np.arange(fine.shape[1]) + 0.5) * fine_spacing
    nx, ny = int(round(LENGTH / spacing)), int(round(WIDTH / spacing))
    x = (np.arange(nx) + 0.5) * spacing
    y = (np.arange(ny) + 0.5) * spacing
    points = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    return RegularGridInterpolator((xf, yf), fine, bounds_error=False, fill_value=None)(points)


def errors(coarse: np.ndarray, mask: np.ndarray, reference: np.ndarray, spacing: float,
           ref_spacing: float = REF_SPACING) -> dict:
    err = np.abs(coarse - restrict(reference, ref_spacing, spacing))
    free = ~mask
    nx, ny = coarse.shape
    x = (np.arange(nx) + 0.5) * spacing
    y = (np.arange(ny) + 0.5) * spacing
    far = np.ones(coarse.shape, bool)
    for yc in (Y_LO, Y_HI):
        far &= np.hypot(x[:, None] - TIP, y[None, :] - yc) > 1.5 * spacing
    return {
        "max": float(err[free].max()),
        "rms": float(np.sqrt(np.mean(err[free] ** 2))),
        "max_beyond_corners": float(err[free & far].max()),
    }


def main(times=(1e-3, 10e-3), spacings=(5e-3, 2.5e-3, 2e-3, 1.25e-3, 0.625e-3)) -> dict:
    image = finger_image(REF_SPACING)
    result: dict = {"reference_spacing": REF_SPACING, "cases": []}
    for t in times:
        t0 = time.perf_counter()
        reference, _ = solve(REF_SPACING, "face", t, image)
        half, half_mask = solve(2 * REF_SPACING, "face", t, image)
        ref_err = errors(half, half_mask, reference, 2 * REF_SPACING)
        print(f"t = {t * 1e3:g} ms: reference {reference.shape} in {time.perf_counter() - t0:.1f} s; "
              f"the grid twice as coarse differs by max {ref_err['max']:.2e}, "
              f"rms {ref_err['rms']:.2e}")
        result.setdefault("reference_check", {})[f"{t:g}"] = ref_err
        for spacing in spacings:
            for scheme in SCHEMES:
                coarse, mask = solve(spacing, scheme, t, image)
                e = errors(coarse, mask, reference, spacing)
                result["cases"].append({"t": t, "spacing": spacing, "scheme": scheme, **e})
                print(f"  dx = {spacing * 1e3:5.3g} mm {scheme:8s}: max {e['max']:.3e}  "
                      f"rms {e['rms']:.3e}  max beyond corners {e['max_beyond_corners']:.3e}")
    # observed orders between successive halvings (5 → 2.5 → 1.25 → 0.625 mm)
    for t in times:
        for scheme in SCHEMES:
            rows = sorted((c for c in result["cases"] if c["t"] == t and c["scheme"] == scheme
                           and c["spacing"] in (5e-3, 2.5e-3, 1.25e-3, 0.625e-3)),
                          key=lambda c: -c["spacing"])
            for key in ("max", "rms", "max_beyond_corners"):
                orders = [math.log2(a[key] / b[key]) for a, b in zip(rows, rows[1:])]
                result.setdefault("orders", []).append(
                    {"t": t, "scheme": scheme, "measure": key, "orders": orders})
                print(f"  order t={t * 1e3:g} ms {scheme:8s} {key:18s}: "
                      + ", ".join(f"{o:.2f}" for o in orders))
    return result


# the channel of a run --------------------------------------------------------------
RUN_RULES = ("face", "sub-cell, inlet on its face", "sub-cell")


def run_channel(folder: Path, n_frames: int):
    """Segmented channel images, diffusivities, p_in and the cell of a run's first frames."""
    import xarray as xr

    from trackers.frames import FrameSource
    from trackers.segmentation import segment_channels

    with xr.open_dataset(folder / "results.nc") as ds:
        d = ds["diffusivity"].values[:n_frames].astype(float)
        attrs = dict(ds.attrs)
    images = segment_channels(FrameSource(folder / "virtual" / "frames"),
                              float(attrs.get("scene_frames_threshold", 0.3)), n_frames=n_frames)
    geometry = dict(length=float(attrs["length"]), width=float(attrs["width"]),
                    gap=float(attrs["gap"]), pixel_size=float(attrs["scene_cell_pixel_size"]))
    return images, d, float(attrs["p_in"]), geometry, float(attrs["frame_interval"])


def image_reference(geometry, images, d, p_in, frame, dt):
    """Crank–Nicolson on the image's pixel grid: the field at each ``t_{k+1}``, frame k's mask.

    Returns the fields ``[k, x, y]`` after frame k (k = 0 … n−1) and the pixel cell.
    """
    from pde_granular.references.crank_nicolson import crank_nicolson_reference

    rows, cols = images.shape[1:]
    cell = HeleShawCell(length=geometry["length"], width=geometry["width"],
                        spacing=(geometry["length"] / cols, geometry["width"] / rows),
                        gap=geometry["gap"], pixel_size=geometry["pixel_size"])
    masks = np.ascontiguousarray(images.transpose(0, 2, 1))
    h = min(cell.spacings)
    # α = D Δt/h² per frame that gives steps of about dt (the step is per frame D)
    alpha = float(np.max(d)) * dt / h**2
    fields = crank_nicolson_reference(cell, p_in, d, masks, frame, alpha, rannacher_steps=1)
    return fields, cell


def run_rule(geometry, spacing, rule, images, d, p_in, frame, tolerance=1e-3):
    """The run's path on a grid of ``spacing``: the field at each ``t_{k+1}`` and the masks."""
    cell = HeleShawCell(length=geometry["length"], width=geometry["width"], spacing=spacing,
                        gap=geometry["gap"], pixel_size=geometry["pixel_size"])
    masks = np.stack([cell.mask_from_image(m) for m in images])
    eq = PorePressurePDE(cell, p_in, float(d[0]))
    state = eq.initial_state()
    fields = []
    for k, (mask, image) in enumerate(zip(masks, images)):
        theta = None
        if rule != "face":
            theta = channel_edge_fractions(cell, mask, image)
            if rule == "sub-cell, inlet on its face":
                theta[0, 0] = 0.5
        eq.set_diffusivity(float(d[k]))
        eq.set_channel_mask(mask, state, edge_fractions=theta)
        state = eq.solve(state, t_range=(k * frame, (k + 1) * frame), solver="exponential",
                         tolerance=tolerance, tracker=None)
        fields.append(state.data.copy())
    return np.array(fields), masks, cell


def at_centres(fields, fine_cell, cell, fine_masks=None, p_in=None):
    """Fine fields at the centres of ``cell``: the fine cell there, or, at a fine vertex
    (an even number of fine cells per coarse cell), the mean of the four around it.

    With ``fine_masks`` (the channel of each fine field) a vertex that touches a channel
    cell reads ``p_in``: the fine grid's channel is the union of its closed channel
    cells with ``p_in`` on their faces, so such a vertex lies on the channel's edge,
    where the solution is ``p_in`` exactly. The mean of the four would put a channel
    cell's ``p_in`` beside a free cell's value half a fine cell from the edge, an error
    of first order in the fine spacing.
    """
    factor = int(round(cell.spacings[0] / fine_cell.spacings[0]))
    nx, ny = cell.shape
    blocks = fields.reshape(len(fields), nx, factor, ny, factor)
    h = factor // 2
    if factor % 2:
        return blocks[:, :, h, :, h]
    out = blocks[:, :, h - 1:h + 1, :, h - 1:h + 1].mean(axis=(2, 4))
    if fine_masks is not None:
        m = np.asarray(fine_masks, bool).reshape(len(fields), nx, factor, ny, factor)
        on_edge = m[:, :, h - 1:h + 1, :, h - 1:h + 1].any(axis=(2, 4))
        out[on_edge] = p_in
    return out


def rule_errors(fields, masks, reference_at_centres, p_in, images=None):
    """Regions of the error at t_k (k = 1 … n−1) before frame k's mask acts; with
    ``images`` (the channel the reference solved, per frame) the corners of the image's
    channel count as corners too."""
    from pde_granular.operators import masked_neighbours
    from pde_granular.references.grid_error import error_regions

    diff, invaded = [], []
    for k in range(1, len(masks)):
        diff.append((fields[k - 1] - reference_at_centres[k - 1]) / p_in)
        new = masks[k - 1] & ~(masks[k - 2] if k >= 2 else np.zeros_like(masks[0]))
        invaded.append(masked_neighbours(new).any(axis=0))
    # the field at t_k ran with frame k−1's channel: its corners are that image's
    return error_regions(diff, masks[1:], invaded=invaded,
                         image_masks=None if images is None else images[:len(masks) - 1])


def _segment_cut(image, xc, yc, di, dj, h, px, py):
    """Distance [spacings] from (xc, yc) to the first channel pixel on the segment of
    length h in direction (di, dj), along the pixel row or column; None if none."""
    rows, cols = image.shape
    if di:
        line, start, pitch, step = image[min(int(yc / py), rows - 1)], xc, px, di
    else:
        line, start, pitch, step = image[:, min(int(xc / px), cols - 1)], yc, py, dj
    first = int(np.floor(start / pitch))
    for n in range(int(np.ceil(h / pitch)) + 1):
        p = first + n * step
        if 0 <= p < line.size and line[p]:
            distance = ((p if step > 0 else p + 1) * pitch - start) * step
            return max(distance, 0.0) / h if distance <= h * (1 + 1e-9) else None
    return None


def cut_prototype(geometry, spacing, images, d, p_in, frame):
    """A rule the package does not have, to measure what the remaining error is made of:
    the segments between two *free* cell centres are cut too, at the first channel pixel
    on them (the free cell's own conductance over that distance to p_in, as for a
    channel neighbour; the two cells then no longer couple, so the operator stays
    symmetric and an M-matrix). Assembled cell by cell with scipy, exact in time
    (``expm_multiply`` of the augmented system per frame): independent of the package's
    kernels and solver. Slow (a Python loop over the cells): 5 mm only.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import expm_multiply

    cell = HeleShawCell(length=geometry["length"], width=geometry["width"], spacing=spacing,
                        gap=geometry["gap"], pixel_size=geometry["pixel_size"])
    nx, ny = cell.shape
    h = cell.spacings[0]
    rows_px, cols_px = images.shape[1:]
    px, py = cell.length / cols_px, cell.width / rows_px
    masks = np.stack([cell.mask_from_image(m) for m in images])
    state = np.zeros(nx * ny)
    fields = []
    for k, (mask, image) in enumerate(zip(masks, images)):
        theta = channel_edge_fractions(cell, mask, image)
        r_idx, c_idx, vals, b = [], [], [], np.zeros(nx * ny)
        dk = float(d[k])
        for i in range(nx):
            for j in range(ny):
                if mask[i, j]:
                    continue
                row, diag = i * ny + j, 0.0
                xc, yc = (i + 0.5) * h, (j + 0.5) * h
                for n, (di, dj) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
                    a, c = i + di, j + dj
                    if a < 0 or (0 <= a < nx and 0 <= c < ny and mask[a, c]):
                        t = theta[n, i, j]
                    elif a >= nx:
                        diag -= 2 * dk / h**2  # the outlet face, p_out = 0
                        continue
                    elif c < 0 or c >= ny:
                        continue  # sealed wall
                    else:
                        t = _segment_cut(image, xc, yc, di, dj, h, px, py)
                        if t is None:
                            diag -= dk / h**2
                            r_idx.append(row), c_idx.append(a * ny + c), vals.append(dk / h**2)
                            continue
                    t = max(t, 0.05)
                    diag -= dk / (t * h**2)
                    b[row] += dk / (t * h**2) * p_in
                r_idx.append(row), c_idx.append(row), vals.append(diag)
        a_mat = sp.csr_matrix((vals, (r_idx, c_idx)), shape=(nx * ny, nx * ny))
        aug = sp.bmat([[a_mat, sp.csr_matrix(b.reshape(-1, 1))],
                       [sp.csr_matrix((1, nx * ny)), None]]).tocsr()
        state[mask.ravel()] = p_in
        state = expm_multiply(aug * frame, np.append(state, 1.0))[:-1]
        fields.append(state.reshape(cell.shape).copy())
    return np.array(fields), masks, cell


def reference_check(geometry, images, d, p_in, frame, dt, reference, spacings=(5e-3, 2e-3)):
    """The pixel-grid reference against the same channel on a grid twice as fine (each
    pixel 2 × 2 cells), read at the coarse centres as the comparison reads it: the
    reference's own error where it is used. Slow (0.9 M cells): the first frames only.
    """
    from pde_granular.references.crank_nicolson import crank_nicolson_reference

    rows, cols = images.shape[1:]
    pitch = (geometry["length"] / cols, geometry["width"] / rows)
    pixel = HeleShawCell(length=geometry["length"], width=geometry["width"], spacing=pitch,
                         gap=geometry["gap"], pixel_size=geometry["pixel_size"])
    half = HeleShawCell(length=geometry["length"], width=geometry["width"],
                        spacing=(pitch[0] / 2, pitch[1] / 2), gap=geometry["gap"],
                        pixel_size=geometry["pixel_size"])
    pixel_masks = images.transpose(0, 2, 1)
    masks = np.ascontiguousarray(pixel_masks.repeat(2, axis=1).repeat(2, axis=2))
    alpha = float(np.max(d)) * dt / min(half.spacings) ** 2
    fine = crank_nicolson_reference(half, p_in, d, masks, frame, alpha, rannacher_steps=1)
    out = {}
    for spacing in spacings:
        cell = HeleShawCell(length=geometry["length"], width=geometry["width"], spacing=spacing,
                            gap=geometry["gap"], pixel_size=geometry["pixel_size"])
        grid = np.stack([cell.mask_from_image(m) for m in images])
        for read, (ma, mb) in {"edge": (pixel_masks, masks), "mean of four": (None, None)}.items():
            a = at_centres(reference[:len(images)], pixel, cell, ma, p_in)
            b = at_centres(fine, half, cell, mb, p_in)
            diff = np.concatenate([np.abs(a[k - 1] - b[k - 1])[~grid[k]] / p_in
                                   for k in range(1, len(images))])
            key = f"{spacing:g}" if read == "edge" else f"{spacing:g}, mean of four"
            out[key] = {"max": float(diff.max()), "rms": float(np.sqrt(np.mean(diff**2)))}
    return out, fine, half, masks


def main_run(folder: Path, n_frames: int = 20, dt: float = 10e-6,
             spacings=(5e-3, 2e-3), check_frames: int = 0) -> dict:
    t0 = time.perf_counter()
    images, d, p_in, geometry, frame = run_channel(folder, n_frames)
    print(f"{n_frames} frames segmented in {time.perf_counter() - t0:.0f} s", flush=True)
    t0 = time.perf_counter()
    reference, pixel_cell = image_reference(geometry, images, d, p_in, frame, dt)
    pixel_masks = images.transpose(0, 2, 1)
    print(f"reference {pixel_cell.shape} (Crank–Nicolson, steps ≈ {dt * 1e6:g} µs) in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    time_frames = min(5, n_frames)
    half, _ = image_reference(geometry, images[:time_frames], d[:time_frames], p_in, frame,
                              dt / 2)
    time_error = float(np.abs(half - reference[:time_frames]).max() / p_in)
    print(f"  halving its step changes it by at most {time_error:.1e} p_in over "
          f"{time_frames} frames", flush=True)
    result: dict = {"run": str(folder), "frames": n_frames, "reference_spacing": pixel_cell.spacings,
                    "reference_dt": dt, "reference_time_error": time_error,
                    "reference_time_error_frames": time_frames, "cases": []}
    for spacing in spacings:
        for rule in RUN_RULES:
            t0 = time.perf_counter()
            fields, masks, cell = run_rule(geometry, spacing, rule, images, d, p_in, frame)
            e = rule_errors(fields, masks,
                            at_centres(reference, pixel_cell, cell, pixel_masks, p_in), p_in,
                            images)
            result["cases"].append({"spacing": spacing, "rule": rule, **e})
            print(f"  dx = {spacing * 1e3:g} mm {rule:28s}: rms {e['rms']:.2e}  max beyond corners "
                  f"{e['max_beyond_corners']:.2e}  at corners {e['max_corners']:.2e}  next to "
                  f"last frame's invasion {e['max_invaded']:.2e}  (settled "
                  f"{e['max_beyond_corners_settled']:.2e}; {time.perf_counter() - t0:.0f} s)",
                  flush=True)
    if check_frames:
        t0 = time.perf_counter()
        n = min(check_frames, n_frames)
        result["reference_check"], fine, half, half_masks = reference_check(
            geometry, images[:n], d[:n], p_in, frame, dt, reference, spacings)
        result["reference_check_frames"] = n
        for key, c in result["reference_check"].items():
            spacing, _, read = key.partition(", ")
            print(f"  the reference against the grid twice as fine at the {float(spacing) * 1e3:g} "
                  f"mm centres ({read or 'edge read'}), frames 1-{n - 1}: max {c['max']:.2e}, "
                  f"rms {c['rms']:.2e} ({time.perf_counter() - t0:.0f} s)", flush=True)
        if n == n_frames:
            # every frame on the finer grid: the package's rule against it as well
            for spacing in spacings:
                fields, masks, cell = run_rule(geometry, spacing, "sub-cell", images, d, p_in, frame)
                fine_at = at_centres(fine, half, cell, half_masks, p_in)
                pixel_at = at_centres(reference, pixel_cell, cell, pixel_masks, p_in)
                # the two references extrapolated to zero spacing at second order (the
                # order of the face rule away from the corners; the edge read is exact)
                references = {"half-pixel grid": fine_at,
                              "extrapolated": fine_at + (fine_at - pixel_at) / 3}
                for name, ref_at in references.items():
                    e = rule_errors(fields, masks, ref_at, p_in, images)
                    result["cases"].append({"spacing": spacing, "rule": "sub-cell",
                                            "reference": name, **e})
                    print(f"  dx = {spacing * 1e3:g} mm sub-cell against the {name} reference: "
                          f"rms {e['rms']:.2e}  max beyond corners {e['max_beyond_corners']:.2e}"
                          f"  at corners {e['max_corners']:.2e}", flush=True)
    t0 = time.perf_counter()
    fields, masks, cell = cut_prototype(geometry, 5e-3, images, d, p_in, frame)
    e = rule_errors(fields, masks, at_centres(reference, pixel_cell, cell, pixel_masks, p_in),
                    p_in, images)
    result["cases"].append({"spacing": 5e-3, "rule": "prototype: free segments cut too", **e})
    print(f"  dx = 5 mm prototype, free segments cut too: rms {e['rms']:.2e}  max beyond "
          f"corners {e['max_beyond_corners']:.2e}  at corners {e['max_corners']:.2e}  next to "
          f"last frame's invasion {e['max_invaded']:.2e}  ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    return result


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, help="a run folder: measure on its channel")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--dt", type=float, default=10e-6,
                        help="Crank–Nicolson step of the pixel-grid reference [s]")
    parser.add_argument("--check-reference", type=int, default=0, metavar="N",
                        help="also solve the first N frames on a grid twice as fine as the "
                             "pixels (0.9 M cells; 7 minutes for 20 frames on a quiet core); "
                             "with N = --frames the package's rule is measured against it too")
    args = parser.parse_args()
    if args.run is None:
        out, name = main(), "channel_edge_convergence.json"
    else:
        out = main_run(args.run, args.frames, args.dt, check_frames=args.check_reference)
        name = "channel_edge_default_run.json"
    path = Path(__file__).with_name("results") / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)
