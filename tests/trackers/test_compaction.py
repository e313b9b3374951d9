"""Compacted zone, front and compaction time against synthetic fields of known truth."""

import numpy as np
import pytest
import xarray as xr

from trackers.compaction import (
    compacted_zone,
    compaction_from_dataset,
    compaction_time,
    front_depth,
    front_speed,
    mean_front_speed,
    outlet_edge,
    zone_area,
)

PIXEL = 0.7e-3
THRESHOLD = 70e-6


def synthetic_displacement(seed, shape=(160, 300), front_px=150.0, noise_holes=0.15,
                           speck_density=0.003):
    """Displacement magnitude with a ragged front, holes inside and specks outside.

    Returns the magnitude [m] and the true zone (x < front(y)).
    """
    rng = np.random.default_rng(seed)
    rows, cols = shape
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    # smooth finger-like front plus a ragged pixel-scale jitter
    front = front_px + 25 * np.sin(2 * np.pi * r / rows) + rng.integers(-3, 4, (rows, 1))
    truth = c < front
    # inside: decays towards the front but stays above threshold, with dropouts
    mag = np.where(truth, THRESHOLD * (1.3 + 2.0 * (1 - c / front)), 0.0)
    holes = truth & (rng.random(shape) < noise_holes)
    mag[holes] = THRESHOLD * rng.uniform(0, 0.9, holes.sum())
    # outside: sub-threshold noise with scattered specks above it
    outside = ~truth
    mag[outside] = np.abs(rng.normal(0, 0.3 * THRESHOLD, outside.sum()))
    specks = outside & (rng.random(shape) < speck_density)
    mag[specks] = THRESHOLD * 2.5
    return mag, truth


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compacted_zone_recovers_known_zone(seed):
    mag, truth = synthetic_displacement(seed)
    radius = 5.0
    zone = compacted_zone(mag, THRESHOLD, radius)
    iou = (zone & truth).sum() / (zone | truth).sum()
    assert iou >= 0.95, iou
    # without the closing the holes and specks spoil the zone
    raw = compacted_zone(mag, THRESHOLD, 0)
    assert (raw & truth).sum() / (raw | truth).sum() < iou
    x = (np.arange(mag.shape[1]) + 0.5) * PIXEL
    true_front = front_depth(truth, x)
    assert abs(front_depth(zone, x) - true_front) <= radius * PIXEL + 1e-12


def test_compacted_zone_keeps_only_largest_cluster_and_handles_nan():
    mag = np.zeros((50, 80))
    mag[10:30, 0:30] = 1.0  # main zone at the inlet
    mag[40:44, 60:64] = 1.0  # isolated speck cluster far away
    mag[20, 5] = np.nan  # no correlation inside the zone
    zone = compacted_zone(mag, 0.5, 2.0)
    assert zone[20, 5]  # closed over
    assert not zone[40:44, 60:64].any()
    # the zone touching the inlet edge keeps its edge column after the closing
    assert zone[10:30, 0].all()
    assert not compacted_zone(np.zeros((5, 5)), 0.5, 1.0).any()


def test_closing_bridges_gaps_smaller_than_twice_the_radius():
    mag = np.zeros((40, 60))
    mag[10:30, 0:20] = 1.0
    mag[10:30, 26:40] = 1.0  # gap of 6 px
    assert compacted_zone(mag, 0.5, 4.0)[20, 22]  # 2r = 8 > 6: bridged
    zone = compacted_zone(mag, 0.5, 2.0)  # 2r = 4 < 6: two clusters, larger kept
    assert zone[20, 5] and not zone[20, 30]


def test_zone_area_front_speed_and_compaction_time():
    zone = np.zeros((10, 20), bool)
    zone[2:5, 0:7] = True
    assert zone_area(zone, 2e-3) == pytest.approx(21 * 4e-6)
    assert zone_area(zone, (1e-3, 3e-3)) == pytest.approx(21 * 3e-6)
    times = np.arange(10) * 1e-3
    front = 0.05 + 2.5 * times  # 2.5 m/s
    front[0] = np.nan  # no zone yet
    speed = front_speed(front, times)
    assert np.isnan(speed[0])
    np.testing.assert_allclose(speed[1:], 2.5)
    v, dv = mean_front_speed(front, times)
    assert v == pytest.approx(2.5) and dv < 1e-9
    # front reaches x = 0.06 between t = 4 ms (0.06) -> first frame with front >= 0.06
    assert compaction_time(front, times, 0.06) == pytest.approx(4e-3)
    assert np.isnan(compaction_time(front, times, 1.0))
    assert np.isnan(front_depth(np.zeros((3, 4), bool), np.arange(4.0)))


def test_bad_input_messages():
    with pytest.raises(ValueError, match="total_displacement_magnitude"):
        compacted_zone(np.zeros(5), 1.0, 1.0)
    with pytest.raises(ValueError, match="threshold"):
        compacted_zone(np.zeros((3, 3)), -1.0, 1.0)
    with pytest.raises(ValueError, match="x_coords"):
        front_depth(np.zeros((3, 4), bool), np.arange(3.0))
    with pytest.raises(ValueError, match="increase"):
        compaction_time([0.1, 0.2], [1.0, 0.5], 0.3)


def test_compaction_from_dataset_matches_frame_by_frame():
    rows, cols = 40, 100
    x = (np.arange(cols) + 0.5) * 3 * PIXEL
    y = (np.arange(rows) + 0.5) * 3 * PIXEL
    times = np.arange(6) * 1e-3
    u = np.zeros((times.size, rows, cols))
    for k in range(times.size):
        u[k, :, : 20 * k] = 1e-4  # front advances 20 points per frame
    ds = xr.Dataset(
        {"u_total": (("time", "y", "x"), u), "v_total": (("time", "y", "x"), 0 * u)},
        coords={"time": times, "y": y, "x": x},
    )
    out = compaction_from_dataset(ds, closing_radius=0.005)
    # the magnitude falls from 1e-4 to 0 between two points: the threshold (70 µm)
    # is crossed 0.3 of a step past the last moved point; the last frame fills the view
    step = x[1] - x[0]
    expected = [np.nan] + [x[20 * k - 1] + 0.3 * step for k in range(1, 5)] + [x[-1]]
    np.testing.assert_allclose(out["front_depth"], expected)
    # (the last frame is stopped by the edge of the view)
    np.testing.assert_allclose(out["front_speed"][2:-2], 20 * (x[1] - x[0]) / 1e-3)
    assert out.attrs["compaction_time"] == pytest.approx(5e-3)
    assert out["zone_area"].attrs["units"] == "m2"


@pytest.mark.parametrize("offset", [0.0, 0.17, 0.5, 0.93])
def test_front_depth_between_grid_points(offset):
    # a ramp |u| = a (x_f - x) ahead of the zone: the threshold contour is a straight
    # line at x_f - threshold / a, wherever it falls between the grid points
    step = 3 * PIXEL
    x = (np.arange(60) + offset) * step
    y = np.arange(20) * step
    x_f = 0.071
    slope = 0.02
    mag = np.broadcast_to(np.clip(slope * (x_f - x), 0, None), (y.size, x.size))
    zone = mag > THRESHOLD
    true_front = x_f - THRESHOLD / slope
    assert front_depth(zone, x, mag, THRESHOLD) == pytest.approx(true_front, abs=1e-12)
    # on the column centres alone the front is off by up to one step
    assert 0 <= true_front - front_depth(zone, x) < step


def test_front_depth_magnitude_needs_threshold_and_shape():
    zone = np.ones((3, 4), bool)
    with pytest.raises(ValueError, match="threshold"):
        front_depth(zone, np.arange(4.0), np.ones((3, 4)))
    with pytest.raises(ValueError, match="shape"):
        front_depth(zone, np.arange(4.0), np.ones((3, 5)), 0.5)


# --- CompactionTracker ---------------------------------------------------------------
from pde.trackers.base import TrackerBase  # noqa: E402

from trackers.analysis_trackers import CompactionTracker  # noqa: E402


class StandInDIC(TrackerBase):
    """Stand-in for the DIC tracker: publishes `last_result` with a front moving at
    `speed` m/s from the inlet (x in metres on a 3-px grid, no time dimension)."""

    def __init__(self, speed=10.0, interrupts=1e-3):
        super().__init__(interrupts=interrupts)
        self.speed = speed
        self.x = (np.arange(120) + 0.5) * 3 * PIXEL
        self.y = (np.arange(40) + 0.5) * 3 * PIXEL
        self.last_result = None

    def handle(self, field, t):
        front = self.speed * t
        u = np.where(self.x[None, :] < front, 1e-4, 0.0) * np.ones((self.y.size, 1))
        self.last_result = xr.Dataset(
            {"u_total": (("y", "x"), u), "v_total": (("y", "x"), np.zeros_like(u))},
            coords={"y": self.y, "x": self.x},
        )


def test_compaction_tracker_in_a_pypde_run(tmp_path):
    import pde

    dic = StandInDIC(speed=10.0)
    path = tmp_path / "compaction.nc"
    tracker = CompactionTracker(dic, path, closing_radius=0.005)
    grid = pde.CartesianGrid([[0, 1], [0, 1]], [4, 4])
    state = pde.ScalarField(grid, 0.0)
    eq = pde.DiffusionPDE(diffusivity=0.0)
    eq.solve(state, t_range=30e-3, dt=1e-4, solver="euler", backend="numpy",
             tracker=[dic, tracker])
    ds = xr.open_dataset(path)
    # front = 10 m/s * t on the DIC points; the step from 1e-4 to 0 crosses the
    # threshold 0.3 of a point spacing past the last moved point
    x = dic.x
    step = x[1] - x[0]
    for t, f in zip(ds["time"].values, ds["front_depth"].values):
        inside = x[x < 10.0 * t]
        if inside.size:
            past = 0.3 * step if inside.size < x.size else 0.0
            assert f == pytest.approx(inside.max() + past)
        else:
            assert np.isnan(f)
    speed = ds["front_speed"].values
    assert np.nanmedian(speed) == pytest.approx(10.0, rel=0.1)
    # outlet (last column, 0.2510 m) reached at t = 26 ms (first frame with 10 t > x[-1] - dx/2)
    assert ds.attrs["compaction_time"] == pytest.approx(26e-3)
    assert ds.attrs["mean_front_speed"] == pytest.approx(10.0, rel=0.05)
    for name in ("front_depth", "zone_area", "front_speed", "compacted_zone"):
        assert "units" in ds[name].attrs
    assert ds["compacted_zone"].dims == ("time", "y_subset", "x_subset")
    assert tracker.dataset()["front_depth"].size == ds["time"].size
    ds.close()


def test_compaction_tracker_constructs_without_arguments_and_skips_missing_dic():
    # useless without a DIC tracker, so py-pde does not know it by name
    with pytest.raises(ValueError, match="compaction"):
        TrackerBase.from_data("compaction")
    tracker = CompactionTracker()
    tracker.handle(None, 0.0)  # no DIC tracker attached: nothing recorded
    tracker.finalize()
    assert tracker.dataset()["front_depth"].size == 0
    assert np.isnan(tracker.compaction_time)


def test_pixel_units_are_refused():
    dic = StandInDIC()
    dic.handle(None, 5e-3)
    dic.last_result["u_total"].attrs["units"] = "px"
    tracker = CompactionTracker(dic)
    with pytest.raises(ValueError, match="pixels"):
        tracker.handle(None, 5e-3)
    ds = dic.last_result.expand_dims(time=[5e-3])
    with pytest.raises(ValueError, match="pixels"):
        compaction_from_dataset(ds)


def outlet_film(speed=2.0, length=0.70, radius=0.015, step=0.004, frames=400, lost=True):
    """DIC totals of a compaction front at ``speed`` [m/s] in a cell of ``length``.

    Behind the front the beads have moved 2 mm along x (far above the 70 µm
    threshold), ahead they creep by 1 µm (noise level). The subsets reach only one
    radius from the wall, and, as in the Lagrangian accumulation of the DIC, a point
    whose material has moved past the last subset centre is lost (NaN): the creep
    loses the last column from the start (in the default virtual run all of it is
    lost within 50 ms).
    """
    x = np.arange(radius + 0.5e-3, length - radius + 1e-9, step)
    y = np.arange(radius, 0.1, step)
    t = np.arange(1, frames + 1) * 1e-3
    moved = x[None, None, :] < speed * t[:, None, None]
    u = np.where(moved, 2e-3, 1e-6) * np.ones((1, y.size, 1))
    if lost:
        u = np.where(x[None, None, :] + u > x[-1], np.nan, u)
    return xr.Dataset(
        {"u_total": (("time", "y", "x"), u), "v_total": (("time", "y", "x"), 0 * u)},
        coords={"time": t, "y": y, "x": x},
        attrs={"subset_radius_px": 15, "pixel_size_m": radius / 15})


def test_compaction_time_of_a_front_reaching_the_outlet():
    ds = outlet_film()
    x, t = ds["x"].values, ds["time"].values
    out = compaction_from_dataset(ds, closing_radius=0.0)
    # the last column is lost, so the zone ends one column short: the old criterion
    # (front at the last column) is never met
    assert np.isnan(compaction_time(out["front_depth"].values, t, x[-1], 0.5 * (x[1] - x[0])))
    assert out.attrs["footprint"] == pytest.approx(0.015)
    # known answer: the true front passes the last column with data, x[-2], at the
    # first frame with 2 m/s * t > x[-2]; the interpolated front of an abrupt step
    # sits just short of the next point, so it may arrive up to one point spacing of
    # travel (4 mm at 2 m/s = 2 ms) earlier
    expected = t[np.argmax(2.0 * t > x[-2])]
    resolution = (x[1] - x[0]) / 2.0
    assert expected - resolution - 1e-9 <= out.attrs["compaction_time"] <= expected
    np.testing.assert_allclose(out["outlet_edge"].values, x[-2])
    # against the wall (0.70 m at 350 ms) t_c is early by the blind strip,
    # (length - edge) / speed = 10 ms, and at most the grid resolution more
    early = 0.70 / 2.0 - out.attrs["compaction_time"]
    assert (0.70 - x[-2]) / 2.0 - 1e-3 <= early <= (0.70 - x[-2]) / 2.0 + resolution + 1e-9
    # without lost points the zone reaches the last column itself, one frame later or so
    full = compaction_from_dataset(outlet_film(lost=False), closing_radius=0.0)
    reach_last = t[np.argmax(2.0 * t > x[-1])]
    assert reach_last - resolution - 1e-9 <= full.attrs["compaction_time"] <= reach_last
    # a front that stops 5 cm short never arrives
    short = compaction_from_dataset(outlet_film(speed=0.3), closing_radius=0.0)
    assert np.isnan(short.attrs["compaction_time"])


def test_outlet_edge_is_bounded_by_one_subset_radius():
    ds = outlet_film()
    x = ds["x"].values
    mag = np.ones((3, x.size))
    mag[:, -10:] = np.nan  # 4 cm lost: more than a subset radius
    assert outlet_edge(mag, x, 0.015) == pytest.approx(x[-1] - 0.015)
    mag[:, :] = np.nan  # nothing measured at all
    assert outlet_edge(mag, x, 0.015) == pytest.approx(x[-1] - 0.015)


def test_compaction_tracker_takes_the_footprint_of_its_dic(tmp_path):
    ds = outlet_film(frames=360)

    class Replay:
        last_result = None

    dic = Replay()
    tracker = CompactionTracker(dic, tmp_path / "c.nc", closing_radius=0.0)
    for k, t in enumerate(ds["time"].values):
        dic.last_result = ds.isel(time=k).drop_vars("time")
        tracker.handle(None, float(t))
    tracker.finalize()
    expected = compaction_from_dataset(ds, closing_radius=0.0).attrs["compaction_time"]
    assert tracker.compaction_time == pytest.approx(expected)
    with xr.open_dataset(tmp_path / "c.nc") as stored:
        assert stored.attrs["footprint"] == pytest.approx(0.015)
        assert stored["outlet_edge"].attrs["units"] == "m"
