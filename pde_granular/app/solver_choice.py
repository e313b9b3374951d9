"""Which py-pde solver a run uses, with its step and options for one frame interval."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["choose_solver", "usable_solvers"]

# fastest first; the first one that is registered with py-pde is used by "auto"
_PREFERRED_SOLVERS = ("exponential",)
# solvers whose propagator assumes a rate affine in P
_LINEAR_ONLY = ("exponential",)
# registered with py-pde but of no use here: stochastic and MPI-only stepping
_UNSUITABLE_SOLVERS = ("milstein", "explicit_mpi")


def usable_solvers() -> list[str]:
    """py-pde's registered solvers by their short names (this package's included),
    less those that do not apply to this deterministic, single-process problem."""
    from pde.solvers import registered_solvers

    return sorted(name for name in registered_solvers()
                  if not name[0].isupper() and name not in _UNSUITABLE_SOLVERS)


def choose_solver(eq, frame_interval: float, name: str = "auto",
                  tolerance: float = 1e-4, dt: float | None = None,
                  edge_fractions=None) -> tuple[str, float | None, dict]:
    """Pick a py-pde solver, its step and options for one frame interval.

    ``auto`` takes the first registered solver of this package built for stiff
    problems (the exponential integrator, for rates affine in P); otherwise explicit
    Euler at 90 % of its stability limit, with a step that divides the frame
    interval exactly. ``edge_fractions`` (the θ of every frame the run will set,
    shape ``(n, 4, nx, ny)``) make that limit hold for the closest channel edge of
    the run, not only for the state at the start: an edge at θ = 0.05 raises the
    stiffness several times, and a fixed step chosen before it forms would diverge.
    """
    registered = usable_solvers()
    if name == "auto":
        name = next((s for s in _PREFERRED_SOLVERS if s in registered
                     and not (eq.nonlinear and s in _LINEAR_ONLY)), "euler")
    if eq.nonlinear and name in _LINEAR_ONLY:
        raise ValueError(f"solver {name!r} needs a rate affine in P; the nonlinear (ideal-gas) "
                         "form needs another solver, e.g. 'euler'")
    if name not in registered:
        raise ValueError(f"unknown solver {name!r}; choose one of {registered}")
    options: dict[str, Any] = {}
    if name in _PREFERRED_SOLVERS:
        # these integrate each interval between interrupts exactly; with no step
        # py-pde also fires the trackers at their own times only (its tolerance is
        # half a step otherwise, which would move mask changes by up to half a frame)
        options["tolerance"] = float(tolerance)
        step = None if dt is None else float(dt)
    else:
        limit = 1.8 / eq.stiffness(edge_fractions)
        step = float(dt) if dt is not None else frame_interval / int(np.ceil(frame_interval / limit))
    return name, step, options
