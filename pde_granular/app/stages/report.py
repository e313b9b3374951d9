"""Stage 6, the report: the paper's figures, drawn from the stored files only."""

from __future__ import annotations

from pathlib import Path
import xarray as xr

from ...io.derived import open_stored
from ...io.schema import STRAIN_FIGURE_VARIABLES
from .derived import at_stored_frames

__all__ = ["draw_figures", "STRAIN_FOR_FIGURES"]

#: the variables of ``strain.nc`` the figures read
STRAIN_FOR_FIGURES = STRAIN_FIGURE_VARIABLES


def _open(path: Path | None):
    return None if path is None or not Path(path).exists() else open_stored(path)


def draw_figures(results: Path | None, files: dict[str, Path], output: Path,
                 frame_interval: float) -> list[Path]:
    """The paper's figures that the stored variables allow (see :mod:`..figures`)."""
    from trackers.coupling import windowed_velocity

    from ..figures import save_all_figures

    if results is None and files.get("dic") is None:
        return []
    pressure = _open(results)  # None in a DIC-only scene: the DIC figures alone
    dic_file = _open(files.get("dic"))
    strain = _open(files.get("strain"))
    dic = dic_file
    if dic is not None and strain is not None:
        # Fig. EF draws the rates, Fig. J the 1 ms increments (the paper's strain maps)
        names = [n for n in STRAIN_FOR_FIGURES if n in strain]
        dic = xr.merge([dic, strain[names]], join="left", combine_attrs="override")
    if dic is not None:
        # the 10 ms velocity windows need every DIC frame, so they come before the
        # selection of the frames with a stored pressure
        dic = windowed_velocity(dic)
        if pressure is not None:
            dic = at_stored_frames(dic, pressure, frame_interval)
    compaction = _open(files.get("compaction"))
    rheology = _open(files.get("rheology"))
    profiles = _open(files.get("analysis"))
    # the stored depths, fits and front, not a second computation inside the figures;
    # only the depths' time series join (the profiles lie on the grid's x, not the DIC's)
    depths = None if profiles is None else profiles[
        [name for name, var in profiles.data_vars.items() if var.dims == ("time",)]]
    stored = [ds for ds in (compaction, rheology, depths) if ds is not None]
    analysis = xr.merge(stored, join="outer", compat="override",
                        combine_attrs="override") if stored else None
    try:
        return list(save_all_figures(pressure, dic, analysis, outdir=output).values())
    finally:
        for ds in (pressure, dic_file, strain, compaction, rheology, profiles):
            if ds is not None:
                ds.close()
