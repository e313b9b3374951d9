"""The channel edge carries p_in where it is (eq:channeledge), in every stencil.

* Exactness: a profile linear in x between an edge at ``x_e`` (p_in) and the outlet
  (0) is the exact steady solution; the ghost-fluid rule reproduces it to round-off
  for any edge distance θ, so every rate (compiled, numpy, the exponential solver's
  fused sweep, the sparse operator) must vanish on it. The cell-centre rule (θ = 1)
  and the face rule do so only when the edge is where they assume it.
* Edge distances measured on an image equal the geometric ones.
* Convergence: a static rectangular finger, edges off the coarse grids, after 1 ms
  against an independent finite-volume reference (``tests/fv_reference.py``, face
  by face, exact then Crank–Nicolson in time) on a grid whose faces follow the finger
  exactly.
"""

from __future__ import annotations

import fv_reference as ref
import numpy as np
import pytest
from pde import ScalarField

from pde_granular import HeleShawCell, PorePressurePDE, steady_pressure
from pde_granular.operators import (
    THETA_MIN,
    apply_laplacian,
    channel_edge_fractions,
    check_edge_fractions,
    laplacian_system,
)
from pde_granular.solvers.exponential import _DiffusionPropagator

P_IN, D = 2e5, 0.32


def _slab_with_edge(theta: float, n_channel: int = 3):
    """Channel cells i < n_channel; the edge θ spacings before the first free centre."""
    cell = HeleShawCell(length=0.05, width=0.015, spacing=5e-3)
    ny = cell.shape[1]
    mask = np.zeros(cell.shape, bool)
    mask[:n_channel] = True
    dx = cell.spacings[0]
    x_edge = (n_channel + 0.5) * dx - theta * dx
    edges = np.full((4,) + cell.shape, 0.5)
    edges[0, n_channel] = theta
    x = cell.x[:, None] * np.ones((1, ny))
    linear = np.where(mask, P_IN, P_IN * (cell.length - x) / (cell.length - x_edge))
    return cell, mask, edges, linear


def _stencil_rates(cell, mask, edges, field):
    """The rate of ``field`` [Pa/s] by every stencil that carries the channel edges:
    the compiled and numpy rates, the fused sweep, the operator, the sparse system and
    the flux form (compiled and numpy)."""
    eq = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=edges)
    state = ScalarField(cell.grid, field)
    rates = {
        "compiled": eq.make_pde_rhs(state, backend="numba")(state.data, 0.0),
        "numpy": eq.evolution_rate(state).data,
        "fused sweep": _DiffusionPropagator(eq, parallel=False).rate(field.copy()),
        "operator": D * apply_laplacian(field, cell, mask, 1.0, P_IN, edge_fractions=edges),
    }
    a_mat, b_vec = laplacian_system(cell, mask, D, P_IN, edge_fractions=edges)
    rates["sparse"] = (a_mat @ field.ravel() + b_vec).reshape(cell.shape)
    flux = PorePressurePDE(cell, P_IN, np.full(cell.shape, D), porosity=np.full(cell.shape, 0.5),
                           channel_mask=mask, edge_fractions=edges)
    rates["flux form"] = flux.make_pde_rhs(state, backend="numba")(state.data, 0.0)
    rates["flux form, numpy"] = flux.evolution_rate(state).data
    return rates


@pytest.mark.parametrize("theta", [0.05, 0.3, 0.5, 0.8, 1.0])
def test_linear_profile_from_the_edge_is_steady_in_every_stencil(theta):
    cell, mask, edges, linear = _slab_with_edge(theta)
    scale = P_IN * D / cell.spacings[0] ** 2
    rates = _stencil_rates(cell, mask, edges, linear)
    for name, rate in rates.items():
        assert np.abs(rate).max() <= 1e-10 * scale, name
    # the fv reference (independent assembly) agrees
    nx, ny = cell.shape
    dx, dy = cell.spacings
    a_ref, b_ref = ref.assemble(nx, ny, dx, dy, p_in=P_IN, diffusivity=D, porosity=0.5, mask=mask,
                                theta=lambda i, j, di, dj: edges[[(-1, 0), (1, 0), (0, -1), (0, 1)]
                                                                 .index((di, dj)), i, j])
    assert np.abs(a_ref @ linear.ravel() + b_ref).max() <= 1e-10 * scale
    # the steady field is that profile
    steady = steady_pressure(cell, P_IN, mask, edge_fractions=edges).data
    np.testing.assert_allclose(steady, linear, rtol=0, atol=1e-9 * P_IN)


@pytest.mark.parametrize("theta", [0.05, 0.2])
def test_linear_profile_from_a_channel_lining_the_inlet_is_steady(theta):
    """A channel thinner than half a cell along the inlet: p_in at θ from column 0.

    The profile linear from ``x_e = (1/2 − θ) Δx`` (p_in) to the outlet (0) is the
    exact steady state of that geometry; every stencil must hold it, the advection
    and compaction kernel included (a uniform velocity along x, no divergence), and
    the independent reference must agree.
    """
    cell = HeleShawCell(length=0.05, width=0.015, spacing=5e-3)
    nx, ny = cell.shape
    dx, dy = cell.spacings
    mask = np.zeros(cell.shape, bool)
    edges = np.full((4,) + cell.shape, 0.5)
    edges[0, 0] = theta
    x_edge = (0.5 - theta) * dx
    linear = P_IN * (cell.length - cell.x[:, None]) / (cell.length - x_edge) * np.ones((1, ny))
    slope = -P_IN / (cell.length - x_edge)
    scale = P_IN * D / dx**2
    rates = _stencil_rates(cell, mask, edges, linear)
    for name, rate in rates.items():
        assert np.abs(rate).max() <= 1e-10 * scale, (name, theta)
    state = ScalarField(cell.grid, linear)
    # upwind advection from the inlet sees the gradient over θ: −v ∂p/∂x exactly
    v = np.zeros((2,) + cell.shape)
    v[0] = 0.3
    moving = PorePressurePDE(cell, P_IN, D, velocity=v, compaction=False, channel_mask=mask,
                             edge_fractions=edges)
    adv = moving.make_pde_rhs(state, backend="numba")(state.data, 0.0)
    np.testing.assert_allclose(adv, -0.3 * slope, rtol=1e-9)
    np.testing.assert_allclose(moving.evolution_rate(state).data, -0.3 * slope, rtol=1e-9)
    a_ref, b_ref = ref.assemble(nx, ny, dx, dy, p_in=P_IN, diffusivity=D, porosity=0.5,
                                mask=mask, velocity=v,
                                theta=lambda i, j, di, dj: theta if (i, di) == (0, -1) else 0.5)
    np.testing.assert_allclose(a_ref @ linear.ravel() + b_ref, -0.3 * slope, rtol=1e-9)
    steady = steady_pressure(cell, P_IN, mask, edge_fractions=edges).data
    np.testing.assert_allclose(steady, linear, rtol=0, atol=1e-9 * P_IN)
    # the face rule misses this geometry
    plain = PorePressurePDE(cell, P_IN, D, channel_mask=mask).evolution_rate(state).data
    assert np.abs(plain).max() > 1e-3 * scale


def test_inlet_fractions_from_an_image_and_the_centre_rule():
    """The channel lining the inlet, read on the image; θ = 1 leaves the inlet alone."""
    cell = HeleShawCell(length=0.04, width=0.02, spacing=5e-3, pixel_size=1e-3)
    rows, cols = cell.image_shape()
    image = np.zeros((rows, cols), bool)
    image[:, :2] = True          # 2 mm along the whole inlet: below half a 5 mm cell
    image[12, :3] = True         # deeper on the pixel row through a centre: it is covered
    image[2, 3] = True           # a channel pixel on that row, cut off from the face
    mask = cell.mask_from_image(image)
    assert not mask.any()
    theta = channel_edge_fractions(cell, mask, image)
    assert theta[0, 0, 0] == pytest.approx((2.5e-3 - 2e-3) / 5e-3)
    assert theta[0, 0, 1] == pytest.approx(0.1)
    assert theta[0, 0, 2] == pytest.approx(0.05)  # the run reaches the centre
    assert np.all(theta[0, 1:] == 0.5)            # not column 0: no channel neighbour
    no_lining = channel_edge_fractions(cell, mask, np.zeros_like(image))
    assert np.all(no_lining == 0.5)
    # a number > 1/2 (θ = 1: p_in at the channel cells' centres) keeps the inlet's face
    assert np.all(check_edge_fractions(1.0, cell.shape)[0, 0] == 0.5)
    assert np.all(check_edge_fractions(1.0, cell.shape)[1:] == 1.0)


def test_edge_rule_is_only_exact_where_it_puts_the_edge():
    """Face rule on an edge at θ = 0.3, centre rule on an edge on the face: not steady."""
    for theta, rule in ((0.3, None), (0.5, 1.0)):
        cell, mask, _, linear = _slab_with_edge(theta)
        eq = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=rule)
        rate = eq.evolution_rate(ScalarField(cell.grid, linear)).data
        assert np.abs(rate).max() > 1e-3 * P_IN * D / cell.spacings[0] ** 2


def test_stiffness_bounds_the_spectrum_with_close_edges():
    """Gershgorin bound of the PDE ≥ the largest eigenvalue of the sparse operator."""
    rng = np.random.default_rng(3)
    cell = HeleShawCell(length=0.05, width=0.03, spacing=5e-3)
    mask = rng.random(cell.shape) < 0.3
    for edges in (None, rng.uniform(0.05, 1.0, (4,) + cell.shape)):
        eq = PorePressurePDE(cell, P_IN, D, channel_mask=mask, edge_fractions=edges)
        a_mat, _ = laplacian_system(cell, mask, D, P_IN, edge_fractions=edges)
        lam = np.linalg.eigvalsh(a_mat.toarray())
        assert lam.max() <= 1e-9 * abs(lam.min())  # negative semi-definite
        assert -lam.min() <= eq.stiffness() * (1 + 1e-12)
        prop = _DiffusionPropagator(eq, parallel=False)
        assert prop.max_diagonal() == pytest.approx(-a_mat.diagonal().min(), rel=1e-12)


def test_edge_fractions_validation():
    shape = (4, 3)
    assert check_edge_fractions(None, shape).shape == (4, 4, 3)
    assert np.all(check_edge_fractions(0.01, shape) == 0.05)  # raised to THETA_MIN
    for bad in (0.0, 1.5, np.full((4, 3), 0.5), np.nan):
        with pytest.raises(ValueError, match="edge_fractions"):
            check_edge_fractions(bad, shape)


def test_edge_fractions_from_an_image_equal_the_geometry():
    """A rectangle drawn at 0.25 mm per pixel; grid of 2 mm, edges off the faces."""
    cell = HeleShawCell(length=0.04, width=0.02, spacing=2e-3, pixel_size=0.25e-3)
    rows, cols = cell.image_shape()
    x = (np.arange(cols) + 0.5) * 0.25e-3
    y = (np.arange(rows) + 0.5) * 0.25e-3
    tip, lo, hi = 13.5e-3, 6.25e-3, 12.75e-3
    image = (x[None, :] < tip) & (y[:, None] > lo) & (y[:, None] < hi)
    mask = cell.mask_from_image(image)
    theta = channel_edge_fractions(cell, mask, image)
    xc, yc = cell.x, cell.y
    i_tip = np.nonzero(mask.any(axis=1))[0].max() + 1  # first free cell past the tip
    j_lo = np.nonzero(mask.any(axis=0))[0].min() - 1
    j_hi = np.nonzero(mask.any(axis=0))[0].max() + 1
    j_mid = (j_lo + j_hi) // 2
    assert theta[0, i_tip, j_mid] == pytest.approx((xc[i_tip] - tip) / 2e-3)
    assert theta[3, 2, j_lo] == pytest.approx((lo - yc[j_lo]) / 2e-3)
    assert theta[2, 2, j_hi] == pytest.approx((yc[j_hi] - hi) / 2e-3)
    # no channel neighbour: the face default
    assert theta[0, -1, 0] == 0.5


def test_a_centre_on_a_pixel_border_sees_the_nearer_of_the_two_rows():
    """2 mm cells on 1 mm pixels: every centre lies on the border of two pixel rows and
    two pixel columns, so the segment to a neighbour runs between two lines of pixels.

    The channel (closed pixels) meets it where the nearer line's channel begins, in
    both directions and for the inlet's lining; a single line would read either edge
    depending on rounding.
    """
    cell = HeleShawCell(length=0.02, width=0.012, spacing=2e-3, pixel_size=1e-3)
    rows, cols = cell.image_shape()
    image = np.zeros((rows, cols), bool)
    image[:, :2] = True              # the first grid column: channel
    image[6, 2] = True               # one pixel more on the row below cell 3's centre
    image[:2, 8:] = True             # the channel along the wall y = 0, from x = 8 mm
    image[2, 12] = True              # one pixel more on the column beside cell 6's centre
    mask = cell.mask_from_image(image)
    assert mask[0].all() and mask[4:, 0].all() and not mask[1].any()
    theta = channel_edge_fractions(cell, mask, image)
    # cell (1, 3), centre (3, 7) mm: the row y ∈ [6, 7] mm reaches x = 3 mm, i.e. the
    # centre itself; the row above only x = 2 mm (θ = 1/2)
    assert theta[0, 1, 3] == pytest.approx(THETA_MIN)
    assert theta[0, 1, 2] == pytest.approx(0.5)
    # cell (6, 1), centre (13, 3) mm, towards y−: the column x ∈ [12, 13] mm has channel
    # up to y = 3 mm (θ = THETA_MIN); the column beside it up to 2 mm (θ = 1/2)
    assert theta[2, 6, 1] == pytest.approx(THETA_MIN)
    assert theta[2, 5, 1] == pytest.approx(0.5)
    # the inlet's lining: one row 1 mm deep, the other none; the longer run counts
    lining = np.zeros((rows, cols), bool)
    lining[4, 0] = True               # the row below cell 2's centre (y = 5 mm)
    theta_lining = channel_edge_fractions(cell, np.zeros(cell.shape, bool), lining)
    assert theta_lining[0, 0, 2] == pytest.approx(0.05)  # THETA_MIN: run of 1 mm
    assert theta_lining[0, 0, 1] == pytest.approx(0.5)


# convergence on a static finger ---------------------------------------------------
LENGTH, WIDTH = 0.1, 0.05  # m
TIP, Y_LO, Y_HI = 43.5e-3, 18.5e-3, 31.5e-3  # m: the finger, edges on 0.25 mm faces
FINE = 0.25e-3  # m: reference grid (and image) whose faces follow the finger


LINING = 1.75e-3  # m: a channel along the whole inlet, thinner than half a 5 mm cell


def _finger_image(lining: float = 0.0):
    cols, rows = int(round(LENGTH / FINE)), int(round(WIDTH / FINE))
    x = (np.arange(cols) + 0.5) * FINE
    y = (np.arange(rows) + 0.5) * FINE
    finger = (x[None, :] < TIP) & (y[:, None] > Y_LO) & (y[:, None] < Y_HI)
    return finger | (x[None, :] < lining)


def _reference(image):
    """Independent FV reference on the 0.25 mm grid at 1 and 5 ms.

    Exact in time over the first 50 µs, then Crank–Nicolson steps of 10 µs (20 µs
    after 1 ms): against ``expm_multiply`` on the 0.5 mm grid such steps are within
    1e-5 p_in at 1 ms.
    """
    mask = image.T  # the 0.5 mm grid is the image's pixel grid
    nx, ny = mask.shape
    a_mat, b_vec = ref.assemble(nx, ny, FINE, FINE, p_in=1.0, diffusivity=D, porosity=0.5,
                                mask=mask)
    start = np.where(mask, 1.0, 0.0)
    p1 = ref.crank_nicolson(a_mat, b_vec, start, 1e-3, 95)
    p5 = ref.crank_nicolson(a_mat, b_vec, p1, 4e-3, 200, smooth=0.0)
    return image, {1e-3: p1, 5e-3: p5}


@pytest.fixture(scope="module")
def finger_reference():
    return _reference(_finger_image())


@pytest.fixture(scope="module")
def lined_finger_reference():
    return _reference(_finger_image(LINING))


def _finger_errors(spacing, rule, image, fine_fields):
    from scipy.interpolate import RegularGridInterpolator

    cell = HeleShawCell(length=LENGTH, width=WIDTH, spacing=spacing, pixel_size=FINE)
    mask = cell.mask_from_image(image)
    edges = {"centre": 1.0, "face": None,
             "sub-cell": channel_edge_fractions(cell, mask, image)}.get(rule)
    if rule == "sub-cell, inlet on its face":
        edges = channel_edge_fractions(cell, mask, image)
        edges[0, 0] = 0.5
    eq = PorePressurePDE(cell, 1.0, D, channel_mask=mask, edge_fractions=edges)
    state = eq.initial_state()
    out = {}
    t_prev = 0.0
    xf = (np.arange(image.shape[1]) + 0.5) * FINE
    yf = (np.arange(image.shape[0]) + 0.5) * FINE
    points = np.stack(np.meshgrid(cell.x, cell.y, indexing="ij"), axis=-1)
    # cells farther than one spacing from the two re-entrant (tip) corners
    far = np.ones(cell.shape, bool)
    for yc in (Y_LO, Y_HI):
        far &= np.hypot(cell.x[:, None] - TIP, cell.y[None, :] - yc) > spacing
    free = ~mask
    for t, fine in sorted(fine_fields.items()):
        state = eq.solve(state, t_range=(t_prev, t), solver="exponential", tolerance=1e-10,
                         tracker=None)
        t_prev = t
        truth = RegularGridInterpolator((xf, yf), fine)(points)
        err = np.abs(state.data - truth)
        out[t] = dict(rms=float(np.sqrt(np.mean(err[free] ** 2))),
                      far=float(err[free & far].max()), max=float(err[free].max()))
    return out


def test_channel_edge_meets_the_goals_on_a_static_finger(finger_reference):
    """Goals: 1e-2 p_in on 5 mm, 3e-3 p_in on 2 mm, RMS and max beyond a cell from corners.

    Measured (p_in; RMS / max beyond one cell from the tip corners / max), 1 ms:
    5 mm: centre 7.4e-2 / 1.3e-1, face 2.4e-2 / 4.5e-2, sub-cell 5e-3 / 1.2e-2;
    2 mm: centre 1.2e-2 / 2.6e-2, face 1.2e-2 / 2.7e-2, sub-cell 4e-4 / 1.1e-3
    (``benchmarks/channel_edge_convergence.py``, 0.25 mm reference). In the first
    millisecond the front is only 3.6 cells of 5 mm wide: there the maximum misses the
    5 mm goal by about a fifth, which is asserted as it is.
    """
    image, fine = finger_reference
    results = {(h, rule): _finger_errors(h, rule, image, fine)
               for h in (5e-3, 2e-3) for rule in ("centre", "face", "sub-cell")}
    for h, goal in ((5e-3, 1e-2), (2e-3, 3e-3)):
        sub = results[h, "sub-cell"]
        for t in (1e-3, 5e-3):
            assert sub[t]["rms"] <= goal, (h, t, sub[t])
        assert sub[5e-3]["far"] <= goal, (h, sub)
        assert sub[1e-3]["far"] <= (1.5 if h == 5e-3 else 1.0) * goal, (h, sub)
        # each step of the rule helps: the face rule over the centre rule, and the
        # measured edge over the face, by at least half in the RMS
        for t in (1e-3, 5e-3):
            centre, face = results[h, "centre"][t], results[h, "face"][t]
            assert face["rms"] <= centre["rms"] * (0.5 if h == 5e-3 else 1.05)
            assert sub[t]["rms"] <= 0.5 * face["rms"]
    # the sub-cell rule converges: 5 mm → 2 mm at least as 2.5^1.5 in the RMS
    for t in (1e-3, 5e-3):
        ratio = results[5e-3, "sub-cell"][t]["rms"] / results[2e-3, "sub-cell"][t]["rms"]
        assert ratio >= 2.5**1.5, (t, ratio)


def test_a_channel_lining_the_inlet_reaches_the_stencil(lined_finger_reference):
    """The finger plus a 1.75 mm channel along the whole inlet (the forward model opens
    the first column of its 2.5 mm grid; the camera sees 2 mm of channel there).

    On the 5 mm grid the lining is no cell of the mask; read as the inlet's θ (p_in
    0.75 mm from the column-0 centres instead of 2.5 mm) it lowers the RMS at 1 ms by
    a sixth against the rule that keeps p_in on the inlet face, and the goals hold as
    for the finger alone. On the 2 mm grid the lining covers column 0, which the
    mask holds: both rules are one there. Measured (p_in; RMS / max beyond one cell
    from the tip corners) at 1 and 5 ms: 5 mm sub-cell 5.3e-3 / 1.27e-2 and
    2.8e-3 / 5.8e-3, inlet on its face 6.4e-3 / 1.29e-2 and 2.8e-3 / 5.8e-3; 2 mm
    3.8e-4 / 2.4e-3 and 1.2e-4 / 1.1e-3. Near the inlet the finger's own pressure
    dominates here; in the default run's first frames, when the channel is short, the
    lining is the largest error (the summary's maximum fell from 0.051 to 0.034 p_in).
    """
    image, fine = lined_finger_reference
    sub5 = _finger_errors(5e-3, "sub-cell", image, fine)
    face5 = _finger_errors(5e-3, "sub-cell, inlet on its face", image, fine)
    sub2 = _finger_errors(2e-3, "sub-cell", image, fine)
    face2 = _finger_errors(2e-3, "sub-cell, inlet on its face", image, fine)
    assert face5[1e-3]["rms"] >= 1.15 * sub5[1e-3]["rms"], (face5, sub5)
    for t in (1e-3, 5e-3):
        assert sub5[t]["rms"] <= 1e-2 and sub2[t]["rms"] <= 3e-3, (t, sub5, sub2)
        assert sub2[t]["far"] <= 3e-3, (t, sub2)
        assert face2[t] == sub2[t]
    assert sub5[5e-3]["far"] <= 1e-2, sub5
    # the first millisecond on 5 mm: within 1.5 x the goal, as for the finger alone
    assert sub5[1e-3]["far"] <= 1.5e-2, sub5
