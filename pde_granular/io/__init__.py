"""Reading and writing of runs: per-frame NetCDF writers, checkpoints and manifests."""

from .checkpoint import (
    Checkpoint,
    ResumeError,
    ResumePoint,
    commit_frame,
    committed_records,
    finish_run,
    load_checkpoint,
    read_manifest,
    reopen_writers,
    resume_point,
    start_run,
)
from .netcdf import FrameWriter, VariableSpec

__all__ = [
    "Checkpoint",
    "FrameWriter",
    "ResumeError",
    "ResumePoint",
    "VariableSpec",
    "commit_frame",
    "committed_records",
    "finish_run",
    "load_checkpoint",
    "read_manifest",
    "reopen_writers",
    "resume_point",
    "start_run",
]
