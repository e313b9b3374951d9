"""Frame-to-frame DIC of a whole film over Dask workers, or serially without Dask.

The pairs are cut into blocks of ``block_size`` consecutive pairs; each block is one
task that reads its own frames and correlates them in order, warm-starting each pair
from the previous one of the block (the first pair of a block starts from FFT seeds).
Results are written to ``dic.nc`` strictly in frame order as blocks complete, the
total Lagrangian displacement is accumulated there, and every pair is committed to
the run manifest and checkpoint (:mod:`pde_granular.io.checkpoint`), so a job that
dies resumes at the block holding the first uncommitted pair. Blocks depend on
nothing but their frames, so any scheduler gives the same numbers as the serial run
with the same ``block_size``. Schedulers: see :func:`pde_granular.app.client.get_client`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from ..io.checkpoint import (
    MANIFEST_NAME,
    ResumeError,
    commit_frame,
    finish_run,
    read_manifest,
    reopen_writers,
    resume_point,
    start_run,
)
from .client import FrameError, get_client, import_distributed

__all__ = ["DIC_FILE", "FrameError", "correlate_block", "correlate_sequence"]

DIC_FILE = "dic.nc"


def _frame_reader(frames: Any, bit_depth: int | None) -> tuple[Any, int, tuple[int, int]]:
    """What a task needs to read frames, the number of frames and their shape.

    A path (folder or TIFF) travels as the path, each task opening it; anything in
    memory travels as the slice of frames a block needs.
    """
    from trackers.frames import FrameSource

    try:
        if isinstance(frames, (str, os.PathLike)):
            source = FrameSource(frames, bit_depth=bit_depth)
            return ("path", os.fspath(frames), bit_depth), len(source), source.shape
        if not isinstance(frames, FrameSource):
            frames = FrameSource(frames, bit_depth=bit_depth)
    except Exception as err:  # noqa: BLE001 - say which film, keep the cause
        where = os.fspath(frames) if isinstance(frames, (str, os.PathLike)) else "the frames given"
        raise FrameError(f"cannot open the film {where}: {type(err).__name__}: {err}") from err
    return ("memory", frames), len(frames), frames.shape


def _read_frame(source: Any, k: int, where: str) -> np.ndarray:
    try:
        return source[k]
    except Exception as err:  # noqa: BLE001 - say which frame, keep the cause
        files = getattr(source, "_files", None)
        name = f" ({files[k].name})" if files is not None and 0 <= k < len(files) else ""
        raise FrameError(
            f"frame {k}{name} of {where} cannot be used: {type(err).__name__}: {err}"
        ) from err


def _block_input(reader: tuple, k0: int, k1: int, roi: Any = None) -> tuple:
    """What one task needs: its frames (or their path) and its part of the ROI."""
    if isinstance(roi, np.ndarray) and roi.ndim == 3:
        # one material region per reference frame: a task gets the ones of its pairs
        roi = roi[k0:k1]
    if reader[0] == "path":
        return reader + (k0, k1, roi)
    source = reader[1]
    return ("arrays", [_read_frame(source, k, "the film") for k in range(k0, k1 + 1)], k0, k1, roi)


def _read_block(spec: tuple) -> tuple[list[np.ndarray], int, Any]:
    """The frames ``k0 … k1`` of a block, its first index and its ROI."""
    if spec[0] == "path":
        from trackers.frames import FrameSource

        _, path, bit_depth, k0, k1, roi = spec
        source = FrameSource(path, bit_depth=bit_depth)
        return [_read_frame(source, k, path) for k in range(k0, k1 + 1)], k0, roi
    _, arrays, k0, k1, roi = spec
    # fresh, aligned copies: buffers unpickled on a worker may sit at any offset, and
    # the vectorised (fastmath) kernels then round sums differently from the serial run
    return [np.array(a, dtype=np.float64, order="C", copy=True) for a in arrays], k0, roi


class _BlockROI:
    """The ROI of a block's pair ``j`` (frames k0+j → k0+j+1), by the film's numbering."""

    def __init__(self, roi: Any, k0: int):
        self.roi, self.k0 = roi, k0

    def __call__(self, j: int) -> np.ndarray | None:
        if callable(self.roi):
            return self.roi(self.k0 + j)
        if isinstance(self.roi, np.ndarray) and self.roi.ndim == 3:
            return self.roi[j]
        return self.roi


def correlate_block(
    spec: tuple,
    first_frame: np.ndarray | None,
    subset_radius: int,
    step: int,
    channel_threshold: float | None,
    correlate_kwargs: Mapping[str, Any],
) -> list:
    """Correlate the consecutive pairs of one block; runs on a worker.

    Returns the :func:`~trackers.dic.correlate` results [px] of pairs ``k0 → k0+1``
    up to ``k1−1 → k1``, each warm-started from the previous pair of the block, by
    the same :class:`trackers.dic_tracker.DICSequence` loop as a serial run: one
    block spanning the whole film reproduces :func:`trackers.dic_tracker.run_dic`.
    """
    from trackers.dic_tracker import DICSequence

    frames, k0, roi = _read_block(spec)
    seq = DICSequence(frames, subset_radius=subset_radius, step=step, roi=_BlockROI(roi, k0),
                      channel_threshold=channel_threshold, initial_frame=first_frame,
                      **correlate_kwargs)
    seq.start(0)
    return [seq.correlate_next(j) for j in range(1, len(frames))]


def _blocks(first_pair: int, n_frames: int, block_size: int) -> list[tuple[int, int]]:
    """Blocks ``(k0, k1)`` of frames; pair ``k`` (frames k → k+1) is in block k // size."""
    start = (first_pair // block_size) * block_size
    return [(k0, min(k0 + block_size, n_frames - 1)) for k0 in range(start, n_frames - 1, block_size)]


def correlate_sequence(
    frames: Any,
    output: str | os.PathLike,
    frame_interval: float = 1e-3,
    cell: Any = None,
    *,
    block_size: int = 20,
    scheduler: Any = None,
    n_workers: int | None = None,
    resume: bool = False,
    bit_depth: int | None = None,
    subset_radius: int = 20,
    step: int = 3,
    roi: Any = None,
    channel_threshold: float | None = None,
    progress: bool = False,
    **correlate_kwargs: Any,
) -> Path:
    """Frame-to-frame DIC of a film, distributed over blocks of frame pairs.

    Parameters
    ----------
    frames : path, FrameSource, ndarray or list of ndarray
        The film (see :class:`trackers.frames.FrameSource`). A path is opened by each
        worker; in-memory frames are sent to the workers block by block.
    output : path
        Run directory; receives ``dic.nc`` (the variables of
        :func:`trackers.dic_tracker.run_dic`, on ``time, y, x`` in SI units, record
        ``k−1`` for frame ``k`` at ``t = k · frame_interval``), ``manifest.json`` and
        ``checkpoint.npz``.
    frame_interval : float
        Time between frames [s].
    cell : HeleShawCell, optional
        Source of the pixel size [m/px].
    block_size : int
        Frame pairs per task. Results depend on it (each block starts cold) but not
        on the scheduler or the number of workers.
    scheduler : None, "local", str or distributed.Client
        See :func:`get_client`.
    n_workers : int, optional
        Workers of a ``"local"`` cluster.
    resume : bool
        Continue an interrupted job in ``output`` after its last committed pair (a
        finished job with the same parameters is returned as it is). Without it, an
        unfinished job in ``output`` is an error rather than overwritten.
    bit_depth : int, optional
        Declared bit depth of integer frames (see ``FrameSource``).
    subset_radius, step, roi, channel_threshold, **correlate_kwargs
        As for :class:`trackers.dic_tracker.DICSequence`; ``roi`` may be a callable
        ``roi(k)`` (it must be picklable to reach the workers).
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        The ``dic.nc`` file (open it with :func:`open_results`).
    """
    from trackers.dic_tracker import DICSequence

    if int(block_size) != block_size or block_size < 1:
        raise ValueError(f"`block_size` must be a whole number of frame pairs >= 1, got {block_size!r}")
    block_size = int(block_size)
    output = Path(output)
    reader, n_frames, shape = _frame_reader(frames, bit_depth)
    if n_frames < 2:
        raise ValueError(f"`frames` must hold at least two frames, got {n_frames}")
    if scheduler is not None and "parallel" not in correlate_kwargs:
        # each worker is one single-threaded process; numba threads would oversubscribe
        correlate_kwargs["parallel"] = False
    seq = DICSequence(np.zeros((2,) + tuple(shape)), frame_interval, cell,
                      subset_radius=subset_radius, step=step, **correlate_kwargs)
    first = None
    if channel_threshold is not None:
        first = _read_block(_block_input(reader, 0, 0))[0][0]
    job = {
        "job": "dic", "n_frames": int(n_frames), "frame_interval": float(frame_interval),
        "pixel_size": float(seq.pixel_size), "subset_radius": int(subset_radius),
        "step": int(step), "block_size": block_size, "channel_threshold": channel_threshold,
        "correlate": {k: v for k, v in correlate_kwargs.items() if k != "parallel"},
        "frames": os.fspath(frames) if isinstance(frames, (str, os.PathLike)) else "in memory",
        "roi": _fingerprint(roi),
    }

    point = _dic_resume_point(output, job) if resume else None
    if point == "complete":
        return output / DIC_FILE  # nothing left to do
    if point is not None:
        writer = reopen_writers(output, point)[DIC_FILE]
        seq.accumulator.restore(point.extra["u_total_px"], point.extra["v_total_px"], point.frame)
        next_pair = point.frame  # record of frame k is pair k-1; continue with pair k
    else:
        start_run(output, job, files=[DIC_FILE])
        writer = seq.writer(output / DIC_FILE)
        next_pair = 0
    manifest = read_manifest(output)

    blocks = _blocks(next_pair, n_frames, block_size)
    args = (first, int(subset_radius), int(step), channel_threshold, dict(correlate_kwargs))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_frames - 1, initial=next_pair, desc="DIC", unit="pair")
    try:
        with get_client(scheduler, n_workers) as client:
            for (k0, _), results in _ordered_results(client, reader, blocks, roi, args):
                for j, res in enumerate(results):
                    if k0 + j < next_pair:
                        continue  # recomputed only to warm-start the rest of its block
                    manifest = _commit_pair(seq, res, k0 + j + 1, writer, output, manifest)
                    next_pair = k0 + j + 1
                    if bar is not None:
                        bar.update(1)
    except BaseException as err:
        writer.close()
        if hasattr(err, "add_note"):
            err.add_note(f"pairs up to frame {next_pair} are committed in {output / DIC_FILE}; "
                         "run again with resume=True to continue")
        try:
            finish_run(output, "failed", error=err)
        except OSError as note_err:  # e.g. the disk is full: keep the original error
            err.add_note(f"the manifest could not be marked failed: {note_err}")
        raise
    finally:
        if bar is not None:
            bar.close()
    writer.close()
    finish_run(output, "complete")
    return output / DIC_FILE


def _commit_pair(seq, res, k: int, writer, output: Path, manifest: dict) -> dict:
    """Add pair ``k−1 → k`` to the totals, append it to ``dic.nc`` and commit it."""
    seq.accumulator.add_result(res)
    t = k * seq.frame_interval
    from trackers.dic_tracker import file_record

    writer.append(t, **file_record(seq.si_fields(res, seq.frame_interval), seq.frame_interval,
                                   writer.variables))
    return commit_frame(
        output, k, t, np.stack([seq.accumulator.u, seq.accumulator.v]),
        records={DIC_FILE: writer}, manifest=manifest, allow_nonfinite=True,
        u_total_px=seq.accumulator.u, v_total_px=seq.accumulator.v,
    )


def _fingerprint(roi: Any) -> str | None:
    """A short text identifying an ROI, so a job is not resumed with another one."""
    if roi is None:
        return None
    if callable(roi):
        return f"callable {getattr(roi, '__qualname__', type(roi).__qualname__)}"
    import hashlib

    arr = np.ascontiguousarray(np.asarray(roi, dtype=bool))
    return f"{arr.shape} sha1 {hashlib.sha1(arr.tobytes()).hexdigest()[:16]}"


def _dic_resume_point(output: Path, job: dict[str, Any]):
    """The resume point of an unfinished DIC job in ``output``, or None to start afresh."""
    if not (output / MANIFEST_NAME).is_file():
        return None
    manifest = read_manifest(output)
    if manifest.get("status") == "complete":
        if manifest.get("scene") != json.loads(json.dumps(job)):
            raise ResumeError(f"{output} holds a finished DIC job with other parameters; "
                              "choose another output directory")
        return "complete"
    if not (output / "checkpoint.npz").is_file():
        return None  # stopped before its first pair was committed
    return resume_point(output, scene=job)


def _ordered_results(client, reader, blocks, roi, args) -> Iterator[tuple[tuple[int, int], list]]:
    """Yield ``(block, results)`` in block order, computing blocks on ``client``.

    With Dask, a bounded window of blocks is in flight and finished blocks wait in a
    buffer until all earlier ones are written, so memory stays bounded by the window
    even when one block is slow.
    """
    if client is None:
        for k0, k1 in blocks:
            yield (k0, k1), correlate_block(_block_input(reader, k0, k1, roi), *args)
        return
    distributed = import_distributed()
    n_threads = sum(client.nthreads().values()) or 1
    window = max(2 * n_threads, 2)
    shared = list(args)
    if shared[0] is not None:
        shared[0] = client.scatter(shared[0], broadcast=True)  # the film's first frame
    pending = iter(enumerate(blocks))
    futures: dict[Any, int] = {}
    ac = distributed.as_completed()

    def submit_next() -> bool:
        try:
            i, (k0, k1) = next(pending)
        except StopIteration:
            return False
        fut = client.submit(correlate_block, _block_input(reader, k0, k1, roi), *shared, pure=False)
        futures[fut] = i
        ac.add(fut)
        return True

    for _ in range(window):
        if not submit_next():
            break
    done_buffer: dict[int, list] = {}
    next_index = 0
    try:
        for fut in ac:
            i = futures.pop(fut)
            done_buffer[i] = fut.result()  # re-raises a worker's error here
            fut.release()
            while next_index in done_buffer:
                yield blocks[next_index], done_buffer.pop(next_index)
                next_index += 1
            while len(futures) + len(done_buffer) < window and submit_next():
                pass
    finally:
        for fut in list(futures):
            fut.cancel()
