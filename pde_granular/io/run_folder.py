"""Run folders that protect themselves: one process at a time, and no run overwritten.

A run holds ``run.lock`` (its PID, host and start time, created atomically) for as
long as it writes into its folder, resumed runs included; a second process is
refused with the first one's PID. A lock left by a process that no longer exists on
this host is stale and taken over. A folder that already holds a run (finished or
not) is never written into by a new run unless it is emptied of that run's files
first (:func:`clear_run_files`, the command line's ``--overwrite``).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from .checkpoint import CHECKPOINT_NAME, MANIFEST_NAME, ResumeError, read_manifest

__all__ = [
    "LOCK_NAME",
    "RunFolderBusy",
    "RunLock",
    "check_new_run",
    "clear_run_files",
    "run_files",
]

LOCK_NAME = "run.lock"
# what a run writes into its folder, besides the NetCDF files and figures
_RUN_FILES = (MANIFEST_NAME, CHECKPOINT_NAME, "summary.md", "truth_comparison.json")
_RUN_DIRS = ("virtual", "dic_job")


class RunFolderBusy(ResumeError):
    """Another live process is writing into the run folder."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class RunLock:
    """Hold ``DIR/run.lock`` while a run writes into ``DIR`` (a context manager).

    Raises
    ------
    RunFolderBusy
        When a live process holds the lock (on another host: any lock, since its
        process cannot be checked from here; remove the file by hand if that run is
        known to be gone).
    """

    def __init__(self, output: str | os.PathLike):
        self.path = Path(output) / LOCK_NAME
        self.owner = {"pid": os.getpid(), "host": socket.gethostname(),
                      "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self.took_over: dict[str, Any] | None = None

    def _holder(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None

    def acquire(self) -> RunLock:
        folder = self.path.parent
        if folder.exists() and not folder.is_dir():
            raise NotADirectoryError(f"the output {folder} is a file, not a directory; choose "
                                     "another output directory")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OSError(err.errno, f"cannot create the output directory {folder}: "
                          f"{err.strerror or err}") from err
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder() or {}
                same_host = holder.get("host") == self.owner["host"]
                pid = holder.get("pid")
                if same_host and isinstance(pid, int) and not _alive(pid):
                    self.took_over = holder  # stale: its process is gone
                    self.path.unlink(missing_ok=True)
                    continue
                raise RunFolderBusy(
                    f"{self.path.parent} is in use by process {pid} on {holder.get('host')} "
                    f"(since {holder.get('started')}); wait for it to finish or choose "
                    f"another output directory (a lock whose process is gone: delete {self.path})"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(self.owner, f)
            return self
        raise RunFolderBusy(f"could not take the lock {self.path}")

    def release(self) -> None:
        holder = self._holder()
        if holder is not None and holder.get("pid") == self.owner["pid"] \
                and holder.get("host") == self.owner["host"]:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def run_files(output: str | os.PathLike) -> list[Path]:
    """The files and folders of a run in ``output`` (what ``--overwrite`` removes).

    The manifest, checkpoint and summary, every NetCDF file and figure at the top
    level, the movie, and the ``virtual/`` and ``dic_job/`` folders; anything else a
    user put there is not the run's and is left alone.
    """
    output = Path(output)
    if not output.is_dir():
        return []
    found = [output / name for name in _RUN_FILES + _RUN_DIRS if (output / name).exists()]
    for pattern in ("*.nc", "fig_*.png", "movie.*"):
        found += sorted(output.glob(pattern))
    return found


def check_new_run(output: str | os.PathLike, *, overwrite: bool = False) -> None:
    """Refuse to start a new run where one exists, or clear it with ``overwrite``."""
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise NotADirectoryError(f"the output {output} is a file, not a directory; choose "
                                 "another output directory")
    existing = run_files(output)
    if not existing:
        return
    if overwrite:
        clear_run_files(output)
        return
    status = "unknown"
    if (output / MANIFEST_NAME).is_file():
        try:
            status = read_manifest(output).get("status", "unknown")
        except (OSError, ValueError, ResumeError):
            status = "unreadable"
    if status == "complete":
        what = "a finished run"
        advice = "choose another output directory, or pass --overwrite to replace it"
    else:
        what = f"a run that did not finish (status {status})"
        advice = (f"continue it with `pde-granular run --resume {output}`, choose another "
                  "output directory, or pass --overwrite to replace it")
    names = ", ".join(p.name for p in existing[:6]) + (", …" if len(existing) > 6 else "")
    raise ResumeError(f"{output} holds {what} ({names}); {advice}")


def clear_run_files(output: str | os.PathLike) -> list[Path]:
    """Remove every file of the run in ``output`` (see :func:`run_files`)."""
    removed = run_files(output)
    for path in removed:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    return removed
