"""The sparse finite-volume operator against a direct stencil, py-pde and exact solutions."""

from __future__ import annotations

import numpy as np
import pde
import pytest

from pde_granular.geometry import HeleShawCell
from pde_granular.operators import apply_laplacian, face_diffusivities, laplacian_system

SQUARE = HeleShawCell(length=0.05, width=0.03, spacing=2e-3)  # 25 x 15
OBLONG = HeleShawCell(length=0.06, width=0.03, spacing=(5e-3, 2e-3))  # 12 x 15


def _random_inputs(cell, seed=0):
    rng = np.random.default_rng(seed)
    shape = cell.shape
    pressure = rng.uniform(-1.0, 3.0, shape)
    mask = rng.random(shape) < 0.2
    field = rng.uniform(0.05, 1.0, shape)
    return pressure, mask, field


def _rate(cell, pressure, **kwargs):
    a_mat, b_vec = laplacian_system(cell, **kwargs)
    return (a_mat @ pressure.ravel() + b_vec).reshape(cell.shape)


@pytest.mark.parametrize("cell", [SQUARE, OBLONG], ids=["square", "dx!=dy"])
@pytest.mark.parametrize("with_mask", [False, True], ids=["no-mask", "mask"])
@pytest.mark.parametrize("kind", ["scalar", "field"])
def test_matrix_matches_stencil(cell, with_mask, kind):
    pressure, mask, field = _random_inputs(cell)
    kwargs = dict(
        channel_mask=mask if with_mask else None,
        diffusivity=0.32 if kind == "scalar" else field,
        p_in=2.5,
        p_out=-0.5,
    )
    direct = apply_laplacian(pressure, cell, **kwargs)
    sparse = _rate(cell, pressure, **kwargs)
    scale = np.abs(direct).max()
    np.testing.assert_allclose(sparse, direct, rtol=0, atol=1e-13 * scale)
    if with_mask:
        assert np.all(direct[mask] == 0)


@pytest.mark.parametrize("cell", [SQUARE, OBLONG], ids=["square", "dx!=dy"])
def test_matrix_matches_pypde_laplace(cell):
    """Without mask and with D = 1 the operator is py-pde's Laplacian with the cell's BCs."""
    pressure, _, _ = _random_inputs(cell, seed=3)
    field = pde.ScalarField(cell.grid, pressure)
    expected = field.laplace(cell.boundary_conditions(1.7, 0.2)).data
    got = _rate(cell, pressure, p_in=1.7, p_out=0.2)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


@pytest.mark.parametrize("cell", [SQUARE, OBLONG], ids=["square", "dx!=dy"])
def test_constant_field_equals_scalar(cell):
    _, mask, _ = _random_inputs(cell)
    a_s, b_s = laplacian_system(cell, mask, 0.32, 1.0)
    a_f, b_f = laplacian_system(cell, mask, np.full(cell.shape, 0.32), 1.0)
    assert abs(a_s - a_f).max() <= 1e-12 * abs(a_s).max()
    np.testing.assert_allclose(b_f, b_s, rtol=1e-14, atol=0)


def test_structure_symmetric_and_mask_rows_empty():
    _, mask, field = _random_inputs(OBLONG, seed=1)
    a_mat, b_vec = laplacian_system(OBLONG, mask, field, 1.0)
    assert abs(a_mat - a_mat.T).max() <= 1e-12 * abs(a_mat).max()
    flat = mask.ravel()
    assert a_mat[flat].nnz == 0
    assert a_mat[:, flat].nnz == 0
    assert np.all(b_vec[flat] == 0)
    # weak diagonal dominance with non-positive row sums: an M-matrix (max principle)
    diag = a_mat.diagonal()
    off = abs(a_mat).sum(axis=1).A1 - np.abs(diag)
    assert np.all(diag[~flat] < 0)
    assert np.all(off[~flat] <= -diag[~flat] * (1 + 1e-12))


def test_uniform_pressure_is_steady():
    """P = p everywhere with p on both faces and in the channel has zero rate."""
    _, mask, field = _random_inputs(SQUARE, seed=2)
    p = 3.0
    rate = _rate(SQUARE, np.full(SQUARE.shape, p), channel_mask=mask, diffusivity=field,
                 p_in=p, p_out=p)
    assert np.abs(rate).max() <= 1e-12 * p / min(SQUARE.spacings) ** 2


@pytest.mark.parametrize("cell", [SQUARE, OBLONG], ids=["square", "dx!=dy"])
def test_linear_profile_is_exact_steady_state(cell):
    """The discrete Laplace equation holds exactly for P = p_in (1 - x/L), and also for a
    diffusivity that varies across the flow only."""
    profile = 2.0 * (1.0 - cell.x / cell.length)
    pressure = np.repeat(profile[:, None], cell.shape[1], axis=1)
    d_y = np.broadcast_to(0.1 + cell.y[None, :] ** 0.5, cell.shape)
    for d in (1.0, d_y):
        rate = _rate(cell, pressure, diffusivity=d, p_in=2.0)
        assert np.abs(rate).max() <= 1e-10 * 2.0 / cell.spacings[0] ** 2


def test_harmonic_face_rule_series_conductance():
    """For D(x) the steady flux is uniform, so pressure drops are q Δx / D_face:
    a layered medium checks the harmonic-mean face rule of the module docstring."""
    cell = SQUARE
    nx, ny = cell.shape
    dx = cell.spacings[0]
    rng = np.random.default_rng(7)
    d_x = rng.uniform(0.1, 2.0, nx)
    field = np.repeat(d_x[:, None], ny, axis=1)
    # resistances of the half cells: inlet face -> centre 0, centre i -> i+1, last -> outlet
    d_face = 2 * d_x[:-1] * d_x[1:] / (d_x[:-1] + d_x[1:])
    resist = np.concatenate([[dx / 2 / d_x[0]], dx / d_face, [dx / 2 / d_x[-1]]])
    p_in = 1.0
    q = p_in / resist.sum()
    profile = p_in - q * np.cumsum(resist)[:-1]
    pressure = np.repeat(profile[:, None], ny, axis=1)
    rate = _rate(cell, pressure, diffusivity=field, p_in=p_in)
    assert np.abs(rate).max() <= 1e-12 * d_x.max() / dx**2
    faces_x, faces_y = face_diffusivities(cell, field)
    np.testing.assert_allclose(faces_x[1:-1, 0], d_face, rtol=1e-14)
    assert np.all(faces_y[:, [0, -1]] == 0)


def test_zero_diffusivity_decouples():
    field = np.ones(SQUARE.shape)
    field[10] = 0.0
    a_mat, _ = laplacian_system(SQUARE, None, field, 1.0)
    ny = SQUARE.shape[1]
    rows = a_mat[10 * ny : 11 * ny]
    # column 10 couples to no other column: its flux faces all have D = 0
    assert np.abs(rows).sum() == 0


def test_bad_input_messages():
    shape = SQUARE.shape
    with pytest.raises(TypeError, match="channel_mask"):
        laplacian_system(SQUARE, np.zeros(shape, dtype=int))
    with pytest.raises(ValueError, match="channel_mask"):
        laplacian_system(SQUARE, np.zeros((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="diffusivity"):
        laplacian_system(SQUARE, diffusivity=-1.0)
    with pytest.raises(ValueError, match="diffusivity"):
        laplacian_system(SQUARE, diffusivity=np.full(shape, np.nan))
    with pytest.raises(ValueError, match="diffusivity.*shape"):
        laplacian_system(SQUARE, diffusivity=np.ones((2, 2)))
    with pytest.raises(ValueError, match="p_in"):
        laplacian_system(SQUARE, p_in=np.inf)
    with pytest.raises(TypeError, match="cell"):
        laplacian_system(SQUARE.grid)
    with pytest.raises(ValueError, match="pressure"):
        apply_laplacian(np.zeros((2, 2)), SQUARE)


def test_paper_grid_operator_shape():
    cell = HeleShawCell()
    mask = np.zeros(cell.shape, dtype=bool)
    mask[:40, 70:90] = True
    a_mat, b_vec = laplacian_system(cell, mask, 0.32, 1e5)
    n = 350 * 160
    assert a_mat.shape == (n, n) and b_vec.shape == (n,)
    assert a_mat.format == "csr" and a_mat.has_canonical_format
