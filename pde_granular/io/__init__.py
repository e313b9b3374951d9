"""Reading and writing of runs: NetCDF frame writers and frame sources."""

from .netcdf import FrameWriter, VariableSpec

__all__ = ["FrameWriter", "VariableSpec"]
