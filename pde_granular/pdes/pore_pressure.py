"""The pore-pressure equation of the packing as a py-pde PDE (eq:airevolution).

    ∂p/∂t = (1/φ) ∇·(φ D ∇p) − v_g·∇p − ((p + P0)/φ) ∇·v_g

with ``p = P_abs − P0`` the overpressure [Pa] above the atmospheric pressure ``P0``,
held at ``p_in`` on the inlet face and on the edge of the air channel, ``0`` on the
outlet face, and sealed on the long sides. The channel edge lies on the faces of the
channel cells, or, given its distance from the neighbouring cell centres (measured on
the camera image), where the image puts it (eq:channeledge in
:mod:`pde_granular.operators`). Which terms are compiled follows from what the
scene provides: without a velocity field the rate is a pure diffusion stencil and
contains no advection or compaction work.

Which pressure each term carries (eq:densityeq with the ideal-gas density
``ρ_f ∝ P_abs``, eq:presseq, eq:airevolution):

* diffusion: the paper linearises only here, ``∇·(P_abs ∇P) ≈ P0 ∇²P``, which gives
  ``D = κ P0/(φ μ)`` (eq:diffconst); ``nonlinear=True`` keeps ``P_abs`` (eq:presseq).
  ``1/φ`` stands outside the divergence (eq:densityeq), so a porosity field enters as
  ``(1/φ) ∇·(φ D ∇p)``; with a uniform φ this is ``∇·(D ∇p)``;
* advection: ``∇P_abs = ∇p``, so overpressure and absolute pressure give the same term;
* compaction: ``−(P_abs/φ) ∇·v_g`` is proportional to the gas density and is not
  linearised, so for the overpressure it reads ``−((p + P0)/φ) ∇·v_g``. Its part
  ``−(P0/φ) ∇·v_g`` does not depend on p: compacting beads raise the pressure even
  where the overpressure is still zero, and it dominates whenever ``p ≪ P0``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numba as nb
import numpy as np
from pde import ScalarField
from pde.pdes.base import PDEBase

from ..validation import (
    check_bool_array,
    check_finite_nonnegative_array,
    check_open_unit_interval,
    check_positive,
)
from ..geometry import HeleShawCell
from ..material import ATMOSPHERIC_PRESSURE, diffusivity as carman_kozeny_diffusivity
from ..operators import THETA_MIN, check_edge_fractions, masked_neighbours
from . import _edges, _kernels

__all__ = ["PorePressurePDE"]


class PorePressurePDE(PDEBase):
    r"""Diffusion–advection–compaction equation of the pore overpressure.

    Parameters
    ----------
    cell : HeleShawCell
        Geometry and grid.
    p_in : float
        Injection overpressure [Pa], held on the inlet face x = 0 and in the channel.
    diffusivity : float, array_like or None
        Pore-pressure diffusivity D [m²/s]: a number (uniform), an ``(nx, ny)`` field
        (flux form ``(1/φ) ∇·(φ D ∇P)``, harmonic face means of ``φ D``) or ``None``
        to derive it from ``porosity`` with the Carman–Kozeny law (eq:diffconst).
    porosity : float or array_like, optional
        Porosity φ [-] of the packing; used by the compaction term, by the flux form
        and by ``diffusivity=None``. A number, or an ``(nx, ny)`` field (then the
        diffusion is in flux form, eq:densityeq). Defaults to 0.56, the paper's
        initial packing.
    velocity : array_like, optional
        Granular velocity ``v_g`` [m/s], shape ``(2, nx, ny)``. Without it the
        advection and compaction terms are not compiled at all.
    advection, compaction : bool
        Include ``−v·∇P`` and ``−((P + P0)/φ)∇·v`` [Pa/s] when a velocity is given.
        The compaction source carries the absolute pressure ``P + P0``: it is affine
        in the overpressure P.
    nonlinear : bool
        Use the ideal-gas form eq:presseq, ``∂P/∂t = (1/(φ P0)) ∇·(φ D (P + P0) ∇P) …``,
        instead of replacing the absolute pressure by ``P0`` in the diffusion term.
    p0 : float
        Atmospheric (reference absolute) pressure P0 [Pa]; defaults to
        :data:`pde_granular.material.ATMOSPHERIC_PRESSURE` (1e5 Pa). It enters the
        compaction source and the ideal-gas form; a given ``diffusivity`` is used as
        it is (``diffusivity=None`` uses the material's P0 in eq:diffconst).
    channel_mask : array_like of bool, optional
        Initial channel mask in the grid layout ``[x, y]``.
    edge_fractions : float or array_like, shape (4, nx, ny), optional
        Distance of the channel edge from the free cell centres (eq:channeledge), see
        :meth:`set_channel_mask`.
    p_out : float
        Outlet overpressure [Pa] (0: the outlet is open to the atmosphere).

    Notes
    -----
    The mask, diffusivity, porosity and velocity live in buffers owned by the PDE. The
    compiled rate reads them at every call, so :meth:`set_channel_mask`,
    :meth:`set_diffusivity`, :meth:`set_porosity` and :meth:`set_velocity` take effect
    immediately in a running simulation and never trigger a recompilation.

    Examples
    --------
    >>> from pde_granular import HeleShawCell, PorePressurePDE
    >>> cell = HeleShawCell(length=0.1, width=0.02, spacing=5e-3)
    >>> eq = PorePressurePDE(cell, p_in=1e5, diffusivity=0.32)
    >>> eq.terms
    ('diffusion',)
    """

    check_implementation = False

    def __init__(
        self,
        cell: HeleShawCell,
        p_in: float,
        diffusivity: float | np.ndarray | None = None,
        *,
        porosity: float | None = None,
        velocity: np.ndarray | None = None,
        advection: bool = True,
        compaction: bool = True,
        nonlinear: bool = False,
        p0: float = ATMOSPHERIC_PRESSURE,
        channel_mask: np.ndarray | None = None,
        p_out: float = 0.0,
        edge_fractions: np.ndarray | float | None = None,
    ):
        super().__init__()
        if not isinstance(cell, HeleShawCell):
            raise TypeError(f"`cell` must be a HeleShawCell, got {type(cell).__name__}")
        self.cell = cell
        self.p_in = check_positive("p_in", p_in)
        self.p_out = check_positive("p_out", p_out, allow_zero=True)
        if self.p_out >= self.p_in:
            raise ValueError(f"`p_out` ({self.p_out} Pa) must be below `p_in` ({self.p_in} Pa)")
        self.p0 = check_positive("p0", p0)
        self.nonlinear = bool(nonlinear)
        shape = cell.shape

        # live buffers: never reassigned, only written in place
        self._mask = np.zeros(shape, dtype=np.bool_)
        # θ of eq:channeledge per cell and direction, and what the fused diffusion
        # sweep of the exponential solver adds to a cell next to the channel:
        # Σ (1/θ − 1)/h² over its channel faces [1/m²] (its neighbour's p_in already
        # enters with 1/h² through the state)
        self._theta = np.full((4,) + shape, 0.5)
        self._theta_is_default = True  # every θ is 1/2: a mask update leaves θ alone
        self._edge_extra = np.zeros(shape)
        # per cell: Σ (1/θ − 2)/h² over its channel faces [1/m²], whose largest
        # positive value is the Gershgorin excess of a close edge (see stiffness)
        self._edge_excess_cells = np.zeros(shape)
        self._edge_excess = 0.0
        # scratch for the flat indices of the cells a mask update changes
        self._changed_cells = np.empty(int(np.prod(shape)), dtype=np.int64)
        # increases with every mask or θ change (the solver's cue to refresh its copies)
        self._mask_version = 0
        if porosity is None:
            porosity = 0.56
        self._porosity_is_field = np.ndim(porosity) != 0
        # φ per cell, read by the compaction and flux-form kernels; a uniform porosity
        # is a constant field that set_porosity refills
        self._phi = np.empty(shape)
        if self._porosity_is_field:
            np.copyto(self._phi, _check_porosity_field(porosity, shape))
        else:
            self._phi.fill(float(check_open_unit_interval("porosity", porosity)))
        self._porosity = np.array([float(self._phi.mean())])
        self._diffusivity = np.zeros(1)
        self._diffusivity_field: np.ndarray | None = None
        if diffusivity is None:
            if self._porosity_is_field:
                self._diffusivity_field = np.ascontiguousarray(
                    carman_kozeny_diffusivity(self._phi), dtype=float)
                self._diffusivity[0] = float(self._diffusivity_field.max())
            else:
                self._diffusivity[0] = carman_kozeny_diffusivity(self._porosity[0])
        elif np.ndim(diffusivity) == 0:
            self._diffusivity[0] = check_positive("diffusivity", diffusivity)
        else:
            field = check_finite_nonnegative_array(
                "diffusivity", diffusivity, shape, positive=True
            )
            self._diffusivity_field = np.ascontiguousarray(field, dtype=float)
            self._diffusivity[0] = float(field.max())
        # the flux-form kernel reads a field; a uniform D in the nonlinear form or with
        # a porosity field is kept as a constant field that set_diffusivity refills
        self._flux_field: np.ndarray | None = self._diffusivity_field
        if self._flux_field is None and (self.nonlinear or self._porosity_is_field):
            self._flux_field = np.full(shape, self._diffusivity[0])

        self._velocity: np.ndarray | None = None
        self._divergence: np.ndarray | None = None
        if velocity is not None:
            self._velocity = np.zeros((2,) + shape)
            self._divergence = np.zeros(shape)
            self.set_velocity(velocity)
        has_velocity = self._velocity is not None
        self._advection = has_velocity and bool(advection)
        self._compaction = has_velocity and bool(compaction)

        if channel_mask is not None or edge_fractions is not None:
            self.set_channel_mask(np.zeros(shape, bool) if channel_mask is None
                                  else channel_mask, edge_fractions=edge_fractions)
        self.mask_updates = 0
        self.compilations = 0

    # description ----------------------------------------------------------------------
    @property
    def terms(self) -> tuple[str, ...]:
        """The terms of eq:airevolution compiled into the rate, in order."""
        terms = ["nonlinear diffusion" if self.nonlinear else "diffusion"]
        if self._advection:
            terms.append("advection")
        if self._compaction:
            terms.append("compaction")
        return tuple(terms)

    @property
    def expression(self) -> str:
        """The compiled right-hand side, P the overpressure and P0 = :attr:`p0`."""
        if self.nonlinear:
            diff = "(1/(φP0))∇·(φD(P+P0)∇P)"
        elif self._porosity_is_field:
            diff = "(1/φ)∇·(φD∇P)"
        elif self._diffusivity_field is not None:
            diff = "∇·(D∇P)"
        else:
            diff = "D∇²P"
        parts = [diff]
        if self._advection:
            parts.append("v·∇P")
        if self._compaction:
            parts.append("((P+P0)/φ)∇·v")
        return " - ".join(parts)

    @property
    def channel_mask(self) -> np.ndarray:
        """Current channel mask ``[x, y]`` (read-only view of the live buffer)."""
        view = self._mask.view()
        view.flags.writeable = False
        return view

    @property
    def edge_fractions(self) -> np.ndarray:
        """θ of eq:channeledge, shape (4, nx, ny) (read-only view of the live buffer)."""
        view = self._theta.view()
        view.flags.writeable = False
        return view

    @property
    def edge_extra(self) -> np.ndarray:
        """``Σ (1/θ − 1)/h²`` [1/m²] over each free cell's channel faces (read-only).

        With the state holding ``p_in`` in the channel, the plain 5-point Laplacian
        plus ``edge_extra · (p_in − P)`` is the stencil of eq:channeledge; the fused
        sweeps of the exponential solver use that form.
        """
        view = self._edge_extra.view()
        view.flags.writeable = False
        return view

    @property
    def diffusivity_value(self) -> float:
        """Current uniform diffusivity [m²/s] (the maximum of a field)."""
        return float(self._diffusivity[0])

    @property
    def diffusivity_field(self) -> np.ndarray | None:
        """Spatially varying diffusivity [m²/s], or None when it is uniform."""
        return None if self._diffusivity_field is None else self._diffusivity_field.copy()

    @property
    def porosity(self) -> float:
        """Current porosity φ [-]: the uniform value, or the mean of a porosity field."""
        return float(self._porosity[0])

    @property
    def porosity_field(self) -> np.ndarray | None:
        """Spatially varying porosity [-], or None when it is uniform."""
        return self._phi.copy() if self._porosity_is_field else None

    @property
    def velocity(self) -> np.ndarray | None:
        """Current granular velocity [m/s], shape ``(2, nx, ny)``, or None."""
        return None if self._velocity is None else self._velocity.copy()

    @property
    def bc(self) -> dict:
        """py-pde boundary conditions equivalent to the compiled stencil."""
        return self.cell.boundary_conditions(self.p_in, self.p_out)

    # live updates ---------------------------------------------------------------------
    def set_channel_mask(self, mask, state: ScalarField | None = None, *,
                         edge_fractions=None) -> None:
        """Replace the channel mask in place; optionally hold ``state`` at ``p_in`` there.

        Parameters
        ----------
        mask : array_like of bool, shape ``(nx, ny)``
            True where the channel (bead-free, at injection pressure) is.
        state : ScalarField, optional
            The live simulation state; its values inside the new mask are set to p_in.
        edge_fractions : float or array_like, shape ``(4, nx, ny)``, optional
            Distance [spacings] from each free cell centre to the channel edge towards
            its neighbour in direction x−, x+, y−, y+, read where that neighbour is in
            the mask (eq:channeledge; e.g. from
            :func:`pde_granular.operators.channel_edge_fractions` on the camera image),
            and towards the inlet's ``p_in`` in the x− entries of column 0 (at most
            1/2, the face x = 0). None: 1/2, the edge on the channel cells' faces and
            the inlet on its face. 1 reproduces the older rule with ``p_in`` at the
            channel cells' centres (the inlet then stays on its face).
        """
        mask = check_bool_array("mask", mask, self.cell.shape)
        # validate everything before any live buffer changes
        load = None
        if edge_fractions is not None:
            theta = np.asarray(edge_fractions, dtype=float)
            if theta.shape == self._theta.shape and _edges.fractions_valid(theta):
                load = theta  # the common case, an image's θ per frame: no temporaries
            else:
                load = check_edge_fractions(edge_fractions, self.cell.shape)  # or raises
        dx, dy = self.cell.spacings
        hx2, hy2 = dx**2, dy**2
        if load is None and self._theta_is_default:
            # θ unchanged: only the changed cells and their neighbours are recomputed
            n_changed, largest = _edges.update_edge_terms(
                self._mask, mask, self._theta, hx2, hy2, self._edge_extra,
                self._edge_excess_cells, self._edge_excess, self._changed_cells)
        else:
            if load is None:
                self._theta.fill(0.5)
            else:
                _edges.load_fractions(load, self._theta, THETA_MIN)
            self._theta_is_default = load is None
            np.copyto(self._mask, mask)
            largest = _edges.rebuild_edge_terms(self._mask, self._theta, hx2, hy2,
                                                self._edge_extra, self._edge_excess_cells)
            n_changed = -1
        self._edge_excess = float(largest)
        if n_changed:
            self._mask_version += 1
        self.mask_updates = getattr(self, "mask_updates", 0) + 1
        if state is not None:
            data = state.data
            if isinstance(data, np.ndarray) and data.shape == mask.shape:
                _edges.hold(data, self._mask, self.p_in)
            else:
                data[mask] = self.p_in

    def set_diffusivity(self, diffusivity) -> None:
        """Replace the diffusivity [m²/s] (a number, or a field if built with one)."""
        if self._diffusivity_field is None:
            if np.ndim(diffusivity) != 0:
                raise ValueError(
                    "this PDE was built with a uniform diffusivity; pass a number, or "
                    "build the PDE with a diffusivity field to vary it in space"
                )
            self._diffusivity[0] = check_positive("diffusivity", diffusivity)
            if self._flux_field is not None:
                self._flux_field.fill(self._diffusivity[0])
        else:
            field = check_finite_nonnegative_array(
                "diffusivity", np.broadcast_to(diffusivity, self.cell.shape),
                self.cell.shape, positive=True,
            )
            np.copyto(self._diffusivity_field, field)
            self._diffusivity[0] = float(field.max())

    def set_porosity(self, porosity, *, update_diffusivity: bool = True) -> None:
        """Set the porosity (eq:porosity) and, by default, D from Carman–Kozeny.

        Parameters
        ----------
        porosity : float or array_like, shape (nx, ny)
            New porosity φ [-], strictly between 0 and 1. A field needs a PDE built
            with a porosity field (its diffusion is then in flux form).
        update_diffusivity : bool
            Also set D = eq:diffconst(φ) [m²/s]; for a porosity field this needs a
            PDE built with a diffusivity field (or ``diffusivity=None``).
        """
        if np.ndim(porosity) == 0:
            phi = float(check_open_unit_interval("porosity", porosity))
            self._phi.fill(phi)
            self._porosity[0] = phi
            if update_diffusivity:
                self.set_diffusivity(carman_kozeny_diffusivity(phi))
            return
        if not self._porosity_is_field:
            raise ValueError(
                "this PDE was built with a uniform porosity; pass a number, or build "
                "the PDE with a porosity field to vary it in space"
            )
        field = _check_porosity_field(porosity, self.cell.shape)
        if update_diffusivity and self._diffusivity_field is None:
            raise ValueError(
                "a porosity field with update_diffusivity=True needs a PDE built with a "
                "diffusivity field (or diffusivity=None); pass update_diffusivity=False"
            )
        np.copyto(self._phi, field)
        self._porosity[0] = float(field.mean())
        if update_diffusivity:
            self.set_diffusivity(carman_kozeny_diffusivity(field))

    def set_velocity(self, velocity) -> None:
        """Replace the granular velocity [m/s], shape ``(2, nx, ny)``."""
        if self._velocity is None:
            raise ValueError(
                "this PDE was built without a velocity field, so its rate has no "
                "advection or compaction terms; pass `velocity=` to the constructor"
            )
        v = np.asarray(getattr(velocity, "data", velocity), dtype=float)
        if v.shape != self._velocity.shape:
            raise ValueError(
                f"`velocity` must have shape {self._velocity.shape} (components, nx, ny) "
                f"in m/s, got {v.shape}"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError("`velocity` contains NaN or infinite values")
        np.copyto(self._velocity, v)
        dx, dy = self.cell.spacings
        # a single row or column has no gradient along it (np.gradient needs two
        # points); its walls are sealed, so that part of ∇·v is taken as zero
        div = np.zeros(self.cell.shape)
        for axis, h in ((0, dx), (1, dy)):
            if v.shape[1 + axis] > 1:
                div += np.gradient(v[axis], h, axis=axis)
        np.copyto(self._divergence, div)

    # numerics -------------------------------------------------------------------------
    def stiffness(self, edge_fractions=None) -> float:
        """Gershgorin bound of the spectral radius of the rate's Jacobian [1/s].

        Parameters
        ----------
        edge_fractions : array_like, shape ``(..., 4, nx, ny)``, optional
            Edge fractions θ (eq:channeledge) that the run will set later, e.g. those of
            every frame of a film: the bound then holds for the largest channel-edge
            term among them as well as for the current one. A fixed-step explicit
            solver needs that, since its step is chosen once, before the channel forms.
        """
        dx, dy = self.cell.spacings
        d = self.diffusivity_value
        if self._porosity_is_field:
            # each face conductance φD is at most max(φD), divided by the cell's φ
            d = float((self._phi * self._flux_field).max() / self._phi.min())
        if self.nonlinear:
            d *= 1.0 + max(self.p_in, self.p_out) / self.p0
        # a channel edge closer than half a cell (θ < 1/2) raises the row sums
        excess = self._edge_excess
        if edge_fractions is not None:
            theta = np.maximum(np.asarray(edge_fractions, dtype=float), THETA_MIN)
            theta = theta.reshape((-1, 4) + tuple(self.cell.shape))
            h2 = np.array([dx**2, dx**2, dy**2, dy**2])[None, :, None, None]
            # Σ_k (1/θ_k − 2)/h_k² per cell, as _edges sums it over the channel faces
            # and the inlet; θ is 1/2 on the other faces, where the term vanishes. Each
            # face is counted only where it raises the sum, so that a θ > 1/2 given on
            # a face without a channel neighbour cannot lower the bound.
            face_terms = np.maximum(1.0 / theta - 2.0, 0.0) / h2
            excess = max(excess, float(face_terms.sum(axis=1).max()))
        rho = d * (4.0 * (1.0 / dx**2 + 1.0 / dy**2) + excess)
        if self._advection:
            rho += 2.0 * (np.abs(self._velocity[0]).max() / dx + np.abs(self._velocity[1]).max() / dy)
        if self._compaction:
            # only −(P/φ)∇·v couples to P; the P0 part is a forcing, not stiffness
            rho += float(np.abs(self._divergence / self._phi).max())
        return float(rho)

    def invariant_bounds(self, p_min: float, p_max: float) -> tuple[float, float]:
        """Interval [Pa] that the exact semi-discrete solution cannot leave.

        Parameters
        ----------
        p_min, p_max : float
            Smallest and largest overpressure [Pa] of the current state.

        Returns
        -------
        lo, hi : float
            Bounds of the overpressure for all later times (``±inf`` where none holds).

        Notes
        -----
        Diffusion and upwind advection satisfy the discrete maximum principle, so
        without compaction P stays in ``[min(p_out, p_min), max(p_in, p_max)]``. The
        compaction source acts on the absolute pressure ``P_abs = P + P0``
        (eq:densityeq): the equation for ``P_abs`` is linear with non-negative
        boundary data, so ``P_abs ≥ 0``, i.e. ``P ≥ −P0``, always holds; where every
        free cell has ``∇·v ≥ 0`` (dilation only) the upper bound of pure diffusion
        holds too, and where every one has ``∇·v ≤ 0`` (compaction only) the lower.
        """
        lo, hi = min(self.p_out, p_min), max(self.p_in, p_max)
        if not self._compaction:
            return lo, hi
        div = self._divergence[~self._mask]
        if p_min < -self.p0:
            return -math.inf, (hi if div.size == 0 or div.min() >= 0 else math.inf)
        if div.size == 0:
            return lo, hi
        lower = lo if div.max() <= 0 else -self.p0
        upper = hi if div.min() >= 0 else math.inf
        return lower, upper

    def make_rate_kernel(self) -> Callable[[np.ndarray, np.ndarray], None]:
        """Compiled ``rate(P, out)`` writing dP/dt [Pa/s] of the 2-D array P into out.

        The kernel reads the live mask, diffusivity, porosity and velocity buffers at
        every call. Only the terms listed in :attr:`terms` are compiled.
        """
        self.compilations += 1
        shape, spacings = self.cell.shape, self.cell.spacings
        if self._flux_field is None:
            diffusion = _kernels.make_uniform_diffusion_kernel(
                shape, spacings, self.p_in, self.p_out, self._mask, self._diffusivity,
                self._theta,
            )
        else:
            diffusion = _kernels.make_flux_diffusion_kernel(
                shape, spacings, self.p_in, self.p_out, self._mask, self._flux_field,
                self._phi, self._theta, nonlinear=self.nonlinear, p0=self.p0,
            )
        if not (self._advection or self._compaction):
            return diffusion

        transport = _kernels.make_advection_compaction_kernel(
            shape, spacings, self.p_in, self.p_out, self._mask, self._velocity,
            self._divergence, self._phi, self._theta,
            advection=self._advection, compaction=self._compaction, p0=self.p0,
        )

        @nb.njit
        def rate(P: np.ndarray, out: np.ndarray) -> None:
            diffusion(P, out)
            transport(P, out)

        return rate

    def make_mask_enforcer(self) -> Callable[[np.ndarray], None]:
        """Compiled ``enforce(P)`` that sets P = p_in inside the live mask."""
        return _kernels.make_mask_enforcer(self._mask, self.p_in)

    def enforce_mask(self, data: np.ndarray) -> None:
        """Set ``data = p_in`` inside the current mask (numpy, in place)."""
        data[self._mask] = self.p_in

    # py-pde interface -----------------------------------------------------------------
    def make_evolution_rate(self, state: ScalarField, backend: Any):
        """Compiled evolution rate for py-pde's numba backend (the only compiled one)."""
        name = getattr(backend, "name", str(backend))
        if name != "numba":
            raise NotImplementedError(
                f"PorePressurePDE has a compiled rate for the numba backend only, not "
                f"for `{name}`; use backend='numba' (or 'numpy' for the reference rate)"
            )
        self._check_state(state)
        kernel = self.make_rate_kernel()

        def pde_rhs(state_data: np.ndarray, t: float = 0) -> np.ndarray:
            out = np.empty_like(state_data)
            kernel(state_data, out)
            return out

        return pde_rhs

    def evolution_rate(self, state: ScalarField, t: float = 0) -> ScalarField:
        """Rate dP/dt [Pa/s] in plain numpy (same stencil as the compiled kernel)."""
        self._check_state(state)
        rate = _numpy_rate(self, state.data)
        return ScalarField(state.grid, rate, label="dP/dt")

    def _check_state(self, state) -> None:
        if not isinstance(state, ScalarField):
            raise TypeError(f"the state must be a py-pde ScalarField, got {type(state).__name__}")
        if tuple(state.grid.shape) != self.cell.shape:
            raise ValueError(
                f"the state has grid shape {tuple(state.grid.shape)} but the cell's grid "
                f"is {self.cell.shape}; create it with `cell.grid`"
            )

    def initial_state(self, value: float = 0.0) -> ScalarField:
        """Uniform initial pressure [Pa] with the channel held at p_in."""
        state = ScalarField(self.cell.grid, float(value), label="pressure")
        self.enforce_mask(state.data)
        return state


def _check_porosity_field(porosity, shape) -> np.ndarray:
    field = np.asarray(porosity, dtype=float)
    if field.shape != tuple(shape):
        raise ValueError(
            f"`porosity` must be a number or an array of the grid shape {tuple(shape)} "
            f"([x, y] like py-pde data), got shape {field.shape}"
        )
    return np.ascontiguousarray(check_open_unit_interval("porosity", field), dtype=float)


def _numpy_rate(eq: PorePressurePDE, P: np.ndarray) -> np.ndarray:
    """Reference rate dP/dt [Pa/s] in numpy with ghost cells (numpy backend and tests).

    Written array-wise, separately from the compiled loops, so the two can check each
    other: flux form ``(1/φ) ∇·(φD ∇P)`` (times ``P_abs/P0`` on the faces for the
    ideal-gas form), upwind advection, and the compaction source with the absolute
    pressure ``P + P0``.
    """
    m = eq._mask
    dx, dy = eq.cell.spacings
    Pm = np.where(m, eq.p_in, P)
    g = np.empty((P.shape[0] + 2, P.shape[1] + 2))
    g[1:-1, 1:-1] = Pm
    # the inlet's p_in at θ from the column-0 centres (2 p_in − P on the face)
    g[0, 1:-1] = P[0] + (eq.p_in - P[0]) / eq._theta[0, 0]
    g[-1, 1:-1] = 2 * eq.p_out - P[-1]
    g[1:-1, 0] = P[:, 0]
    g[1:-1, -1] = P[:, -1]
    # the ghost of a boundary cell mirrors that cell's own value, not the p_in it would
    # get as a masked neighbour
    c = P
    phi = eq._phi
    # neighbour values x−, x+, y−, y+; a channel neighbour becomes the ghost that puts
    # p_in on the channel edge (eq:channeledge)
    touching = masked_neighbours(m)
    nbr = [g[:-2, 1:-1].copy(), g[2:, 1:-1].copy(), g[1:-1, :-2].copy(), g[1:-1, 2:].copy()]
    for k in range(4):
        nbr[k] = np.where(touching[k], c + (eq.p_in - c) / eq._theta[k], nbr[k])
    gl, gr, gd, gu = nbr
    if eq._flux_field is None:
        d = eq.diffusivity_value
        lap = (gl - 2 * c + gr) / dx**2 + (gd - 2 * c + gu) / dy**2
        rate = d * lap
    else:
        # conductance K = φD = κP0/μ: eq:densityeq has 1/φ outside the divergence
        K = phi * eq._flux_field
        Kg = np.pad(K, 1, mode="edge")

        def k(k1, k2, p1, p2):
            kk = 2 * k1 * k2 / (k1 + k2)
            if eq.nonlinear:
                kk = kk * (1 + 0.5 * (p1 + p2) / eq.p0)
            return kk

        neighbours_k = (Kg[:-2, 1:-1], Kg[2:, 1:-1], Kg[1:-1, :-2], Kg[1:-1, 2:])
        flux = []
        for kdir in range(4):
            f = k(neighbours_k[kdir], K, nbr[kdir], c) * (nbr[kdir] - c)
            # the channel edge: the cell's own K, P_abs of the edge and cell values
            edge = k(K, K, eq.p_in, c) * (nbr[kdir] - c)
            flux.append(np.where(touching[kdir], edge, f))
        fl, fr, fd, fu = flux
        # Dirichlet faces: half-cell distance (the inlet's θ), face value on both sides
        # of the mean
        fl[0] = k(K[0], K[0], eq.p_in, eq.p_in) * (eq.p_in - c[0]) / eq._theta[0, 0]
        fr[-1] = k(K[-1], K[-1], eq.p_out, eq.p_out) * 2 * (eq.p_out - c[-1])
        rate = ((fl + fr) / dx**2 + (fd + fu) / dy**2) / phi
    if eq._advection or eq._compaction:
        v = eq._velocity
        if eq._advection:
            back_x = (c - gl) / dx
            fwd_x = (gr - c) / dx
            back_y = (c - gd) / dy
            fwd_y = (gu - c) / dy
            rate = rate - np.where(v[0] > 0, v[0] * back_x, v[0] * fwd_x)
            rate = rate - np.where(v[1] > 0, v[1] * back_y, v[1] * fwd_y)
        if eq._compaction:
            # the gas density, hence the source, is proportional to P_abs = P + P0
            rate = rate - (c + eq.p0) / phi * eq._divergence
    rate[m] = 0.0
    return rate
