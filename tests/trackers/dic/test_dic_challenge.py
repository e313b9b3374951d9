"""DIC Challenge 1.0, Sample 14: bias, noise and spatial resolution against the command.

The three deformed images carry a sinusoidal x-displacement of amplitude 0.1 px whose
frequency rises along x; ``command.csv`` lists three commanded fields. Which field
belongs to which image is established here by correlation, not assumed. Run with
``pytest -s`` to print the numbers.
"""

from pathlib import Path

import numpy as np
import pytest

from trackers.dic import correlate, subset_template

DATA = Path("/work/shared/data/dic_challenge_14")
LEVELS = ("L1", "L3", "L5")
ROWS = slice(140, 450)  # central rows: whole subsets; fewer points keep the test short

if not (DATA / "command.csv").exists():
    pytest.skip("DIC Challenge sample 14 is not available", allow_module_level=True)

tifffile = pytest.importorskip("tifffile")


@pytest.fixture(scope="module")
def command():
    return np.loadtxt(DATA / "command.csv", delimiter=",")


@pytest.fixture(scope="module")
def reference():
    return tifffile.imread(DATA / "Sample14_Reference.tif")


def local_wavenumber(signal: np.ndarray) -> np.ndarray:
    """Instantaneous wavenumber [rad/px] of a chirp from its analytic signal."""
    from scipy.signal import hilbert

    phase = np.unwrap(np.angle(hilbert(signal)))
    return np.gradient(phase)


@pytest.mark.parametrize("level", LEVELS)
def test_sample14(level, reference, command):
    deformed = tifffile.imread(DATA / f"Sample14_{level}_Amp0.1b.tif")
    radius = 20
    res = correlate(reference[ROWS], deformed[ROWS], subset_radius=radius, step=4)
    assert int(res.converged.sum()) == res.u.size  # the whole field correlates
    x = res.x.values
    u = res.u.values
    # identify the commanded field: the pair whose displacement matches the result
    rms_by_pair = [
        float(np.sqrt(np.nanmean((u - command[x, 1 + 2 * j]) ** 2))) for j in range(3)
    ]
    pair = int(np.argmin(rms_by_pair))
    assert rms_by_pair[pair] < 0.02
    assert sorted(rms_by_pair)[1] > 0.05  # unambiguous
    truth = command[:, 1 + 2 * pair]
    err = u - truth[x]
    bias = float(np.nanmean(err))
    rms = float(np.sqrt(np.nanmean(err**2)))
    noise = float(np.nanmean(np.nanstd(err, axis=0)))  # scatter across y at fixed x
    v_rms = float(np.sqrt(np.nanmean(res.v.values**2)))  # commanded v is zero

    # spatial resolution: the recovered amplitude follows the first-order subset's
    # transfer function, the template mean of cos(k ξ) at the local wavenumber k(x)
    k = local_wavenumber(truth)
    off_x, _ = subset_template(radius)
    windows = []
    for x0 in range(256, 2048, 256):
        m = (x >= x0) & (x < x0 + 256)
        um = np.nanmean(u[:, m], axis=0)
        cm = truth[x[m]]
        measured = float(np.sum(um * cm) / np.sum(cm * cm))
        predicted = float(np.mean([np.mean(np.cos(kk * off_x)) for kk in k[x[m]]]))
        windows.append((x0, measured, predicted))
    # first x where the predicted attenuation reaches 10 %
    transfer = np.array([np.mean(np.cos(kk * off_x)) for kk in k])
    below = np.flatnonzero(transfer < 0.9)
    x10 = int(below[0]) if below.size else None
    # measured: first window centre where the recovered amplitude ratio drops below
    # 0.9, linearly interpolated between window centres
    centres = np.array([w[0] + 128 for w in windows], dtype=float)
    ratios = np.array([w[1] for w in windows])
    low = np.flatnonzero(ratios < 0.9)
    x10_measured = None
    if low.size and low[0] > 0:
        i = low[0]
        f = (ratios[i - 1] - 0.9) / (ratios[i - 1] - ratios[i])
        x10_measured = float(centres[i - 1] + f * (centres[i] - centres[i - 1]))
    print(
        f"\nSample14 {level} (command pair {pair}): bias {bias:+.5f} px, RMS {rms:.5f} px, "
        f"noise {noise:.5f} px, v RMS {v_rms:.5f} px, predicted 10 % attenuation at "
        f"x = {x10} px, measured at x = {x10_measured}; windows (x0, measured, predicted): "
        + ", ".join(f"({a}, {b:.3f}, {c:.3f})" for a, b, c in windows)
    )
    assert abs(bias) <= 0.003
    assert rms <= 0.015
    assert noise <= 0.012
    assert v_rms <= 0.015
    for x0, measured, predicted in windows:
        if predicted > 0.8:
            assert measured == pytest.approx(predicted, abs=0.08), x0


def test_sample14_second_order_resolves_the_fast_end(reference, command):
    """On L5 (fastest chirp) quadratic subsets keep the amplitude where affine ones
    lose 17 %, as the quadratic least-squares transfer function predicts."""
    deformed = tifffile.imread(DATA / "Sample14_L5_Amp0.1b.tif")
    radius = 20
    res = correlate(reference[ROWS], deformed[ROWS], subset_radius=radius, step=4, shape_order=2)
    x = res.x.values
    u = res.u.values
    rms = [float(np.sqrt(np.nanmean((u - command[x, 1 + 2 * j]) ** 2))) for j in range(3)]
    truth = command[:, 1 + 2 * int(np.argmin(rms))]
    k = local_wavenumber(truth)
    off_x, off_y = subset_template(radius)
    basis = np.c_[np.ones(off_x.size), off_x, off_y, off_x**2, off_x * off_y, off_y**2]
    lines = []
    for x0 in range(256, 2048, 256):
        m = (x >= x0) & (x < x0 + 256)
        um = np.nanmean(u[:, m], axis=0)
        cm = truth[x[m]]
        measured = float(np.sum(um * cm) / np.sum(cm * cm))
        predicted = float(np.mean([
            np.linalg.lstsq(basis, np.cos(kk * off_x), rcond=None)[0][0] for kk in k[x[m]][::8]
        ]))
        first = float(np.mean([np.mean(np.cos(kk * off_x)) for kk in k[x[m]]]))
        lines.append(f"({x0}, {measured:.3f}, {predicted:.3f}, first-order {first:.3f})")
        assert measured == pytest.approx(predicted, abs=0.06), x0
    err = u - truth[x]
    print(f"\nSample14 L5, second order: RMS {np.sqrt(np.nanmean(err**2)):.5f} px, noise "
          f"{np.nanmean(np.nanstd(err, axis=0)):.5f} px; windows: " + ", ".join(lines))
    assert first < 0.85 < measured  # the last window: affine subsets lose, quadratic keep
