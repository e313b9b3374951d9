"""Can a zero-warp ZNCC check tell a subset that has not moved from one that has?

The candidate speed lever for the DIC (skip the IC-GN iterations of subsets that have
not moved) needs a test that a subset's displacement is below the DIC's own noise
(0.008 px on the default film) without correlating it. This computes 1 − ZNCC at
zero warp between consecutive frames of a virtual run's film, for every subset that
stays clear of the channel, and sorts the subsets by their true increment (the
truth's ``displacement_*_image``, which needs a run written with every pixel: one
from before the truth kept the DIC's pixels only, or ``run_virtual_experiment``
without ``truth_points``). It prints which fraction of moving subsets would pass the
level that 99 % of the resting ones stay below.

Usage::

    python benchmarks/zero_warp_check.py RUN_FOLDER [--radius 15 --step 4]
"""
import argparse
from pathlib import Path

import numpy as np
import tifffile
import xarray as xr

parser = argparse.ArgumentParser(description="zero-warp ZNCC against the true increment")
parser.add_argument("run", type=Path)
parser.add_argument("--radius", type=int, default=15)
parser.add_argument("--step", type=int, default=4)
parser.add_argument("--frames", type=int, nargs="+", default=[10, 30, 50])
args = parser.parse_args()
t = xr.open_dataset(args.run / "virtual" / "truth.nc")
r, step = args.radius, args.step
yy, xx = np.mgrid[-r:r + 1, -r:r + 1]; disk = (xx**2 + yy**2) <= r * r
rows_all = []
variances = []
mags = []
for k in args.frames:
    a = tifffile.imread(args.run / "virtual" / "frames" / f"frame_{k - 1:04d}.tif").astype(float) / 255
    b = tifffile.imread(args.run / "virtual" / "frames" / f"frame_{k:04d}.tif").astype(float) / 255
    ys = np.arange(r, a.shape[0] - r, step); xs = np.arange(r, a.shape[1] - r, step)
    tu = t.displacement_x_image.values[k]; tv = t.displacement_y_image.values[k]
    mask = t.channel_mask_image.values[k - 1].astype(bool) | t.channel_mask_image.values[k].astype(bool)
    for y in ys:
        for x in xs:
            if mask[y - r:y + r + 1, x - r:x + r + 1][disk].any():
                continue
            f = a[y - r:y + r + 1, x - r:x + r + 1][disk]; g = b[y - r:y + r + 1, x - r:x + r + 1][disk]
            f = f - f.mean(); g = g - g.mean()
            zncc = (f @ g) / np.sqrt((f @ f) * (g @ g))
            rows_all.append(1 - zncc)
            variances.append(f @ f / f.size)
            mags.append(np.hypot(tu[y, x], tv[y, x]))
d = np.array(rows_all)
m = np.array(mags)
var = np.array(variances)
still = m < 1e-3
print(f"subsets {d.size}, still (<1e-3 px) {still.mean():.2f}")
q = np.quantile(d[still], [0.5, 0.99, 0.999])
print("1-ZNCC of still subsets: median %.2e, 99%% %.2e, 99.9%% %.2e" % tuple(q))
for lo, hi in ((1e-3, 0.01), (0.01, 0.02), (0.02, 0.05), (0.05, 0.1), (0.1, 0.2)):
    sel = (m >= lo) & (m < hi)
    if sel.any():
        print(f"true |increment| in [{lo}, {hi}) px: {sel.sum():5d} subsets, "
              f"{np.mean(d[sel] <= q[1]):.2f} of them pass the still subsets' 99 % level")

# per subset: the noise part of 1 - ZNCC is about sigma_n^2 / var(f); with sigma_n^2
# from the resting subsets, the excess over it is what a motion would add
noise = np.median(d[still] * var[still])
excess = d * var / noise
level = np.quantile(excess[still], 0.99)
print(f"noise-normalised: noise variance {noise:.2e} (sigma_n = {np.sqrt(noise):.4f} of full scale)")
for lo, hi in ((1e-3, 0.01), (0.01, 0.02), (0.02, 0.05), (0.05, 0.1), (0.1, 0.2)):
    sel = (m >= lo) & (m < hi)
    if sel.any():
        print(f"true |increment| in [{lo}, {hi}) px: {np.mean(excess[sel] <= level):.2f} pass "
              "the resting subsets' 99 % level")
