"""Run manifest and state checkpoints: a run that dies can be resumed, not redone.

An output directory of a run holds, beside its NetCDF files,

``manifest.json``
    What the run is (the scene as a dict, package versions), its ``status``
    (``running``, ``complete``, ``failed``), the last committed frame index and
    time, and the record count of each NetCDF file at that frame.
``checkpoint.npz``
    Everything needed to continue the simulation after the last committed frame:
    the pressure state, ``t``, the frame index, porosity, diffusivity, and any
    further arrays the caller adds.

A frame is *committed* in this order: (1) every NetCDF record of the frame is
appended and flushed (:meth:`FrameWriter.append`), (2) the checkpoint is replaced,
(3) the manifest is replaced. Both replacements are atomic (a temporary file in the
same directory, then :func:`os.replace`), so whenever the process dies the directory
holds a complete old or a complete new version of each; with ``durable=True`` the
files and the directory are also ``fsync``-ed, which a power cut needs. The checkpoint is
the authority: a crash between (2) and (3) leaves the manifest one frame behind and
:func:`resume_point` follows the checkpoint; a crash between (1) and (2) leaves
records beyond the checkpoint's counts, which :func:`reopen_writers` overwrites.

The calls a frame loop needs are :func:`start_run`, :func:`commit_frame` after each
frame, :func:`finish_run` at the end (also with ``status="failed"``), and on resume
:func:`resume_point` plus :func:`reopen_writers`.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from .netcdf import FrameWriter

__all__ = [
    "MANIFEST_NAME",
    "CHECKPOINT_NAME",
    "ResumeError",
    "Checkpoint",
    "ResumePoint",
    "package_versions",
    "write_json_atomic",
    "write_npz_atomic",
    "start_run",
    "read_manifest",
    "commit_frame",
    "finish_run",
    "load_checkpoint",
    "check_resumable",
    "resume_point",
    "reopen_writers",
    "committed_records",
]

MANIFEST_NAME = "manifest.json"
CHECKPOINT_NAME = "checkpoint.npz"
_FORMAT_VERSION = 1
_PACKAGES = ("pde-granular", "py-pde", "numba", "numpy", "scipy", "scikit-image",
             "xarray", "netCDF4", "dask", "distributed")
# names stored in the checkpoint by commit_frame itself
_CORE = ("state", "t", "frame", "porosity", "diffusivity", "records_names",
         "records_counts", "format_version")


class ResumeError(RuntimeError):
    """An output directory that cannot be resumed; the message says why."""


class Checkpoint(NamedTuple):
    """Contents of ``checkpoint.npz``.

    ``state`` is the pressure field [Pa] after frame ``frame`` at time ``t`` [s];
    ``records`` maps each NetCDF file name to its committed record count; ``extra``
    holds the further arrays given to :func:`commit_frame`.
    """

    state: np.ndarray
    t: float
    frame: int
    porosity: float
    diffusivity: float
    records: dict[str, int]
    extra: dict[str, np.ndarray]


class ResumePoint(NamedTuple):
    """Where a resumed run continues: unpack as ``state, t, frame, *_``.

    ``frame`` is the last committed frame; the run continues with ``frame + 1``
    from ``state`` at time ``t`` [s].
    """

    state: np.ndarray
    t: float
    frame: int
    porosity: float
    diffusivity: float
    records: dict[str, int]
    extra: dict[str, np.ndarray]
    manifest: dict[str, Any]


# solver statistics of a run in pieces: counts add up, extremes take the larger one
_ADDITIVE_STATS = ("steps", "rate_evaluations", "uniformization_intervals", "estimated_error_sum")


def accumulate_solver_info(before: Mapping[str, Any] | None, piece: Mapping[str, Any]) -> dict[str, Any]:
    """Solver statistics over a whole run from those of its earlier pieces and this one.

    Counts (``steps``, ``rate_evaluations``, ...) are summed, maxima (``*_max``,
    ``estimated_error*``) take the larger value, everything else is this piece's. Only
    numbers and strings are kept (what a NetCDF attribute can hold).
    """
    out = {k: v for k, v in piece.items() if isinstance(v, (int, float, str, np.number))}
    for key, old in (before or {}).items():
        new = out.get(key)
        if not isinstance(new, (int, float, np.number)) or isinstance(new, bool):
            continue
        old = float(old)
        if key in _ADDITIVE_STATS:
            total = old + float(new)
        elif key.endswith("_max") or key.startswith("estimated_error"):
            total = max(old, float(new))
        else:
            continue
        out[key] = int(round(total)) if isinstance(new, (int, np.integer)) else total
    return out


def solver_stats_from_extra(extra: Mapping[str, Any]) -> dict[str, Any]:
    """The accumulated solver statistics stored with a checkpoint (``solver_*`` arrays)."""
    return {k[len("solver_"):]: v.item() if hasattr(v, "item") else v
            for k, v in extra.items() if k.startswith("solver_")}


def package_versions() -> dict[str, str]:
    """Installed versions of the packages that shape the numbers."""
    out = {}
    for pkg in _PACKAGES:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _fsync_dir(directory: Path) -> None:
    # the rename itself is only durable once the directory entry is on disk
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, write, durable: bool) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        # also on KeyboardInterrupt: never leave a half-written temporary behind
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if durable:
        _fsync_dir(path.parent)


def write_json_atomic(path: str | os.PathLike, obj: Any, *, durable: bool = True) -> None:
    """Replace ``path`` by the JSON text of ``obj`` in one atomic step.

    The rename is atomic for any crash of the process; ``durable`` adds the
    ``fsync`` calls that make it survive a power cut as well.
    """
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default).encode()
    _atomic_write(Path(path), lambda fh: fh.write(text), durable)


def write_npz_atomic(path: str | os.PathLike, *, durable: bool = True, **arrays: Any) -> None:
    """Replace ``path`` by an uncompressed ``.npz`` of ``arrays`` in one atomic step."""
    _atomic_write(Path(path), lambda fh: np.savez(fh, **arrays), durable)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"cannot store a {type(value).__name__} in the run manifest")


def read_manifest(output: str | os.PathLike) -> dict[str, Any]:
    """The manifest of an output directory."""
    path = Path(output) / MANIFEST_NAME
    if not path.is_file():
        raise ResumeError(f"{Path(output)} has no {MANIFEST_NAME}; it is not a run directory")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:  # cannot happen with atomic writes, but say so
        raise ResumeError(f"{path} is not valid JSON: {err}") from err


def start_run(
    output: str | os.PathLike,
    scene: Mapping[str, Any],
    files: Mapping[str, str] | list[str] = (),
    **info: Any,
) -> dict[str, Any]:
    """Create the output directory and its manifest with ``status = "running"``.

    Parameters
    ----------
    output : path
        Output directory (created).
    scene : mapping
        The run's full parameters as plain data (e.g. ``Scene.tables``); stored so a
        resumed run can check it continues the same experiment.
    files : list of str or mapping
        NetCDF file names in ``output`` written frame by frame (``name -> role`` or
        just names).
    **info
        Further JSON-serialisable entries (e.g. ``n_frames``).

    Returns
    -------
    dict
        The manifest as written.
    """
    output = Path(output)
    try:
        output.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        reason = err.strerror or str(err)
        raise OSError(err.errno, f"cannot create the output directory {output}: {reason}") from err
    if (output / MANIFEST_NAME).exists():
        old = read_manifest(output)
        if old.get("status") == "running":
            raise ResumeError(
                f"{output} holds a run that did not finish (last committed frame "
                f"{old.get('last_frame')}); resume it or choose another output directory"
            )
    names = list(files) if not isinstance(files, Mapping) else list(files.keys())
    manifest = {
        "format_version": _FORMAT_VERSION,
        "status": "running",
        "scene": json.loads(json.dumps(dict(scene), default=_json_default)),
        "versions": package_versions(),
        "started": _now(),
        "updated": _now(),
        "last_frame": -1,
        "last_time": None,
        "files": {name: {"records": 0} for name in names},
        **info,
    }
    for stale in (CHECKPOINT_NAME,):
        try:
            (output / stale).unlink()
        except FileNotFoundError:
            pass
    write_json_atomic(output / MANIFEST_NAME, manifest)
    return manifest


def commit_frame(
    output: str | os.PathLike,
    frame: int,
    t: float,
    state: np.ndarray,
    *,
    porosity: float = np.nan,
    diffusivity: float = np.nan,
    records: Mapping[str, int | FrameWriter] | None = None,
    manifest: dict[str, Any] | None = None,
    allow_nonfinite: bool = False,
    durable: bool = False,
    **extra: Any,
) -> dict[str, Any]:
    """Commit frame ``frame``: write the checkpoint, then update the manifest.

    Call it after the frame's records were appended (each append flushes).

    Parameters
    ----------
    output : path
        Run directory made by :func:`start_run`.
    frame : int
        Index of the frame just finished (0-based).
    t : float
        Simulation time after that frame [s].
    state : ndarray
        Pressure field [Pa] (the py-pde ``ScalarField.data``, layout ``[x, y]``);
        must be finite, since a NaN state would poison every resumed frame.
    porosity, diffusivity : float
        Current porosity [1] and diffusivity [m² s⁻¹] (eq:porosity, eq:diffconst).
    records : mapping, optional
        ``file name -> record count`` or ``-> FrameWriter`` (its ``n_frames`` is
        taken) for each NetCDF file of the run.
    manifest : dict, optional
        The manifest returned by the previous call (saves re-reading it).
    allow_nonfinite : bool
        Accept NaN in ``state`` (e.g. DIC displacements of subsets that could not
        be correlated); a pressure state must stay finite.
    durable : bool
        ``fsync`` checkpoint and manifest (survives a power cut, not only a killed
        process; four disk round trips per frame). Match the writers' ``durable``.
    **extra : array_like
        Further state needed to continue (e.g. the DIC reference frame index).

    Returns
    -------
    dict
        The updated manifest; pass it to the next call.
    """
    output = Path(output)
    frame = int(frame)
    if frame < 0:
        raise ValueError(f"`frame` must be a frame index >= 0, got {frame}")
    t = float(t)
    if not np.isfinite(t):
        raise ValueError(f"`t` must be finite, got {t}")
    state = np.asarray(state)
    if not np.issubdtype(state.dtype, np.number):
        raise TypeError(f"`state` must be a numeric array, got dtype {state.dtype}")
    if not allow_nonfinite and not np.all(np.isfinite(state)):
        bad = int(np.count_nonzero(~np.isfinite(state)))
        raise ValueError(
            f"`state` of frame {frame} has {bad} NaN or infinite values; the frame is not "
            f"committed and the checkpoint of the previous frame is kept"
        )
    clash = set(extra) & set(_CORE)
    if clash:
        raise ValueError(f"extra checkpoint entries {sorted(clash)} clash with reserved names")
    if manifest is None:
        manifest = read_manifest(output)
    counts = {name: int(getattr(value, "n_frames", value))
              for name, value in (records or {}).items()}
    previous = int(manifest.get("last_frame", -1))
    if frame <= previous:
        raise ValueError(
            f"frame {frame} was already committed (last committed frame {previous}); "
            "frames must be committed in increasing order"
        )
    names = np.array(list(counts), dtype=str)
    write_npz_atomic(
        output / CHECKPOINT_NAME,
        state=state,
        t=np.float64(t),
        frame=np.int64(frame),
        porosity=np.float64(porosity),
        diffusivity=np.float64(diffusivity),
        records_names=names,
        records_counts=np.array([counts[n] for n in counts], dtype=np.int64),
        format_version=np.int64(_FORMAT_VERSION),
        durable=durable,
        **{k: np.asarray(v) for k, v in extra.items()},
    )
    manifest = dict(manifest)
    manifest["last_frame"] = frame
    manifest["last_time"] = t
    manifest["updated"] = _now()
    files = {name: dict(entry) for name, entry in manifest.get("files", {}).items()}
    for name, n in counts.items():
        files.setdefault(name, {})["records"] = n
    manifest["files"] = files
    write_json_atomic(output / MANIFEST_NAME, manifest, durable=durable)
    return manifest


def finish_run(
    output: str | os.PathLike,
    status: str = "complete",
    *,
    error: BaseException | str | None = None,
    manifest: dict[str, Any] | None = None,
    **info: Any,
) -> dict[str, Any]:
    """Mark the run ``complete`` or ``failed`` (with the error message).

    A failed run keeps its checkpoint, so it can still be resumed; a complete one
    keeps it too, as a record of the final state.
    """
    if status not in ("complete", "failed"):
        raise ValueError(f"`status` must be 'complete' or 'failed', got {status!r}")
    output = Path(output)
    manifest = dict(read_manifest(output) if manifest is None else manifest)
    # a crash between checkpoint and manifest leaves the manifest one frame behind
    ckpt = output / CHECKPOINT_NAME
    if ckpt.is_file():
        cp = load_checkpoint(output)
        if cp.frame > int(manifest.get("last_frame", -1)):
            manifest["last_frame"], manifest["last_time"] = cp.frame, cp.t
    manifest["status"] = status
    manifest["updated"] = _now()
    if status == "failed":
        manifest["error"] = (f"{type(error).__name__}: {error}"
                             if isinstance(error, BaseException) else str(error or "unknown"))
    else:
        manifest.pop("error", None)
        manifest["finished"] = _now()
    manifest.update(info)
    write_json_atomic(output / MANIFEST_NAME, manifest)
    return manifest


def load_checkpoint(output: str | os.PathLike) -> Checkpoint:
    """Read ``checkpoint.npz`` of a run directory."""
    path = Path(output) / CHECKPOINT_NAME
    if not path.is_file():
        raise ResumeError(
            f"{Path(output)} has no {CHECKPOINT_NAME}: no frame was committed, so there is "
            "nothing to resume; start the run again"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # noqa: BLE001 - any unreadable file means the same thing
        raise ResumeError(f"{path} cannot be read ({type(err).__name__}: {err})") from err
    missing = [k for k in _CORE if k not in arrays]
    if missing:
        raise ResumeError(f"{path} lacks the entries {missing}; it was not written by commit_frame")
    records = {str(n): int(c) for n, c in zip(arrays["records_names"], arrays["records_counts"])}
    return Checkpoint(
        state=arrays["state"],
        t=float(arrays["t"]),
        frame=int(arrays["frame"]),
        porosity=float(arrays["porosity"]),
        diffusivity=float(arrays["diffusivity"]),
        records=records,
        extra={k: v for k, v in arrays.items() if k not in _CORE},
    )


def committed_records(output: str | os.PathLike) -> dict[str, int]:
    """Committed record count of each NetCDF file (0 before the first commit)."""
    output = Path(output)
    if (output / CHECKPOINT_NAME).is_file():
        return load_checkpoint(output).records
    return {name: 0 for name in read_manifest(output).get("files", {})}


def check_resumable(output: str | os.PathLike, scene: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The manifest of a run that may be continued with ``scene``.

    Raises
    ------
    ResumeError
        No manifest, the run is already complete, or its scene differs from ``scene``
        (resuming with other parameters would splice two experiments into one file).
    """
    output = Path(output)
    manifest = read_manifest(output)
    if manifest.get("status") == "complete":
        raise ResumeError(f"the run in {output} is already complete; nothing to resume")
    if scene is not None:
        given = json.loads(json.dumps(dict(scene), default=_json_default))
        if given != manifest.get("scene"):
            diff = _differences(given, manifest.get("scene", {}))
            raise ResumeError(
                f"the parameters differ from those the run in {output} started with "
                f"(differences: {', '.join(diff)}); resume with the same scene and settings"
            )
    return manifest


def resume_point(output: str | os.PathLike, scene: Mapping[str, Any] | None = None) -> ResumePoint:
    """Where an interrupted run in ``output`` continues.

    Parameters
    ----------
    output : path
        Run directory.
    scene : mapping, optional
        The scene of the resumed run; it must equal the stored one (resuming with
        other parameters would splice two experiments into one file).

    Raises
    ------
    ResumeError
        No manifest or checkpoint, the run is already complete, the scene differs,
        or a NetCDF file holds fewer records than were committed.
    """
    output = Path(output)
    manifest = check_resumable(output, scene)
    cp = load_checkpoint(output)
    if cp.frame < int(manifest.get("last_frame", -1)):
        raise ResumeError(
            f"{CHECKPOINT_NAME} is at frame {cp.frame} but {MANIFEST_NAME} says frame "
            f"{manifest['last_frame']} was committed; the directory was changed by hand"
        )
    for name, n in cp.records.items():
        path = output / name
        if not path.is_file():
            raise ResumeError(f"{path} is missing; {n} committed record(s) are lost")
        n_file = _record_count(path)
        if n_file < n:
            raise ResumeError(
                f"{path} holds {n_file} records but {n} were committed; the file was "
                "truncated or replaced"
            )
    return ResumePoint(cp.state, cp.t, cp.frame, cp.porosity, cp.diffusivity,
                       cp.records, cp.extra, manifest)


def _differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two nested dicts differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _differences(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".") or "scene"]


def _record_count(path: Path) -> int:
    import netCDF4

    try:
        with netCDF4.Dataset(path, "r") as ds:
            return len(ds.dimensions["time"])
    except OSError as err:
        raise ResumeError(f"{path} cannot be opened ({err}); its committed records are lost") from err


def reopen_writers(
    output: str | os.PathLike,
    point: ResumePoint | None = None,
    *,
    durable: bool = False,
) -> dict[str, FrameWriter]:
    """Reopen every NetCDF file of a run for appending after its last committed record.

    Records written after the checkpoint (a crash between append and commit) are
    overwritten by the next appends. Also sets ``status = "running"`` again.

    Returns
    -------
    dict
        ``file name -> FrameWriter`` (caller closes them).
    """
    output = Path(output)
    point = resume_point(output) if point is None else point
    writers: dict[str, FrameWriter] = {}
    try:
        for name, n in point.records.items():
            writers[name] = FrameWriter(output / name, mode="a", start=n, durable=durable)
    except BaseException:
        for w in writers.values():
            w.close()
        raise
    manifest = dict(point.manifest)
    manifest["status"] = "running"
    manifest.pop("error", None)
    manifest["resumed"] = list(manifest.get("resumed", [])) + [
        {"at": _now(), "after_frame": point.frame}]
    manifest["last_frame"], manifest["last_time"] = point.frame, point.t
    write_json_atomic(output / MANIFEST_NAME, manifest)
    return writers
