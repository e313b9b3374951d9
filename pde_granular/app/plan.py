"""What a scene needs: the components a run builds, and how it is checkpointed.

Only what the scene asks for is built. The plan decides from the scene which parts
run: the pressure PDE and its terms (advection and compaction only with a velocity
source), the Laplace solve (only when storage compares with it), DIC (only when an
analysis needs displacements), strains, compaction, rheology and patterns. Parts
left out are never constructed or compiled; the run records the plan in
``results.nc`` (global attribute ``components``) and in ``summary.md``.
"""

from __future__ import annotations

import os

from .scenes import Scene

__all__ = ["check_memory", "checkpoint_blockers", "frame_files", "memory_estimate", "plan_components"]


def plan_components(scene: Scene) -> dict[str, bool]:
    """Which parts a scene needs; everything not listed as True is left out."""
    a, m, f = scene.analyses, scene.material, scene.frames
    pressure = a.pressure
    velocity = pressure and m.velocity != "none"
    needs_dic = f.has_images and (a.wants_dic() or (velocity and m.velocity == "dic"))
    return {
        "virtual_experiment": f.source == "virtual",
        # the channel masks of the film serve the PDE and the DIC region of interest
        "segmentation": f.has_images and (pressure or needs_dic),
        "pressure": pressure,
        "diffusion": pressure,
        "nonlinear": pressure and m.nonlinear,
        "advection": velocity and m.advection,
        "compaction_source": velocity and m.compaction,
        "porosity_update": pressure and m.update_porosity,
        "laplace": pressure and a.laplace,
        "profiles": pressure and a.profiles,
        "dic": needs_dic,
        "strain": needs_dic and a.strain,
        "compaction_zone": needs_dic and a.compaction,
        "rheology": needs_dic and a.rheology and pressure,
        "patterns": pressure and a.patterns,
        "figures": a.figures,
    }


def checkpoint_blockers(scene: Scene, plan: dict[str, bool]) -> list[str]:
    """Why a run of this scene is not checkpointed frame by frame (empty: it is).

    Such a run still resumes (:func:`~pde_granular.app.pipeline.run_scene`), by
    starting over with what it finished before the stop: the virtual experiment and
    the distributed DIC pairs.
    """
    out = []
    if not plan["pressure"]:
        out.append("there is no pressure simulation to checkpoint (a DIC-only scene)")
    if plan["dic"] and scene.analyses.scheduler:
        out.append("the DIC is distributed (its job in dic_job/ resumes by itself)")
    if plan["dic"] and scene.material.velocity == "dic":
        out.append("the pressure is advected with the in-loop DIC velocity")
    return out


def frame_files(plan: dict[str, bool]) -> list[str]:
    """The NetCDF files a run appends to frame by frame (and commits per frame)."""
    files = ["results.nc"] if plan["pressure"] else []
    if plan["dic"]:
        files.append("dic.nc")
    if plan["strain"]:
        files.append("strain.nc")
    if plan["compaction_zone"]:
        files.append("compaction.nc")
    return files


# bytes per grid cell of the live run: state, rate and solver work arrays, the
# Laplace factorisation's fill (a 2-D nested-dissection LU holds ~10-20 entries per
# unknown) and the truth's fields; per pixel: the spline images, their gradients
# and the rendering buffers of one frame
_BYTES_PER_CELL = 400
_BYTES_PER_PIXEL = 200


def memory_estimate(scene: Scene, plan: dict[str, bool]) -> dict[str, float]:
    """A rough upper estimate of a run's peak memory [bytes], by what it scales with."""
    c, n = scene.cell, scene.time.n_frames
    cells = round(c.length / c.spacing) * round(c.width / c.spacing)
    pixels = round(c.length / c.pixel_size) * round(c.width / c.pixel_size) \
        if scene.frames.has_images else 0
    # one channel mask per frame and cell (and pixel); a virtual experiment also keeps
    # its true velocity per frame and cell for the transport terms
    per_frame = 1 + (16 if plan["virtual_experiment"] else 0)
    parts = {"[cell] spacing": cells * (_BYTES_PER_CELL + per_frame * n)}
    if pixels:
        parts["[cell] pixel_size"] = pixels * (_BYTES_PER_PIXEL + n)
    return parts


def check_memory(scene: Scene, plan: dict[str, bool], available: float | None = None) -> None:
    """Refuse a scene whose run would not fit in memory, before any work starts.

    ``available`` defaults to the machine's physical memory [bytes].
    """
    from .scenes import SceneError

    if available is None:
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    parts = memory_estimate(scene, plan)
    total = sum(parts.values())
    if total > 0.8 * available:
        largest = max(parts, key=parts.get)
        raise SceneError(
            f"scene {scene.name!r} needs about {total / 2**30:.1f} GiB, more than this "
            f"machine's {available / 2**30:.1f} GiB allows; most of it scales with "
            f"{largest} and [time] n_frames (a coarser {largest}, fewer frames or a "
            "smaller cell reduce it)")
