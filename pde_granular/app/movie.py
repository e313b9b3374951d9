"""A movie of a run: the pressure with the channel, the DIC speed and the compacted zone
side by side, one video frame per stored pressure frame, with its time stamp.

Written as MP4 (H.264) through ``imageio-ffmpeg``, whose wheel carries ffmpeg; as an
animated GIF (Pillow) where ffmpeg cannot run. Drawn from the stored files only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io.derived import open_stored
from ..io.schema import subset_dims

__all__ = ["write_movie"]


def _open(path: Path):
    return open_stored(path) if path.is_file() else None


def _record_at(ds: xr.Dataset | None, t: float):
    """The record of ``ds`` at time ``t`` (None without one: DIC starts at frame 1)."""
    if ds is None:
        return None
    k = int(np.argmin(np.abs(ds["time"].values - t)))
    if abs(float(ds["time"].values[k]) - t) > 1e-9 + 1e-6 * abs(t):
        return None
    return ds.isel(time=k)


def _speed_at(dic: xr.Dataset | None, t: float):
    record = _record_at(dic, t) if dic is not None and "vx" in dic else None
    return None if record is None else np.hypot(record["vx"].values, record["vy"].values)


def _zone_at(comp: xr.Dataset | None, t: float):
    record = _record_at(comp, t) if comp is not None and "compacted_zone" in comp else None
    return None if record is None else record["compacted_zone"].values


def _frame(pressure: xr.Dataset, k: int, dic, comp, speed_max: float) -> np.ndarray:
    t = float(pressure["time"].values[k])
    p_in = float(pressure.attrs.get("p_in", np.nanmax(pressure["pressure"].values)))
    x, y = pressure["x"].values, pressure["y"].values
    panels = 1 + (dic is not None) + (comp is not None)
    fig = Figure(figsize=(4.2 * panels, 2.6), dpi=100)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    extent = (x[0], x[-1], y[0], y[-1])
    p = pressure["pressure"].values[k].T
    axes[0].imshow(p / p_in, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
    axes[0].contour(x, y, pressure["channel_mask"].values[k].T, levels=[0.5], colors="w",
                    linewidths=0.6)
    axes[0].set_title("P / p_in and channel", fontsize=9)
    i = 1
    if dic is not None:
        speed = _speed_at(dic, t)
        ydim, xdim = subset_dims(dic)
        dx, dy = dic[xdim].values, dic[ydim].values
        axes[i].imshow(np.zeros((2, 2)) if speed is None else speed, origin="lower",
                       extent=(dx[0], dx[-1], dy[0], dy[-1]), vmin=0, vmax=speed_max,
                       cmap="magma")
        axes[i].set_title("DIC speed (m/s)", fontsize=9)
        i += 1
    if comp is not None:
        zone = _zone_at(comp, t)
        ydim, xdim = subset_dims(comp)
        cx, cy = comp[xdim].values, comp[ydim].values
        axes[i].imshow(np.zeros((2, 2)) if zone is None else zone, origin="lower",
                       extent=(cx[0], cx[-1], cy[0], cy[-1]), vmin=0, vmax=1, cmap="Greys")
        axes[i].set_title("compacted zone", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"t = {t * 1e3:7.1f} ms", fontsize=10)
    fig.tight_layout()
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3]
    # H.264 wants even sides
    return np.ascontiguousarray(rgb[: rgb.shape[0] // 2 * 2, : rgb.shape[1] // 2 * 2])


def write_movie(run: str | Path, path: str | Path | None = None, *, fps: float = 10.0,
                progress: bool = False) -> Path:
    """Write the movie of the run in folder ``run`` (default ``run/movie.mp4``).

    Returns the path written: ``.mp4``, or ``.gif`` where ffmpeg is unavailable.
    """
    run = Path(run)
    if not (run / "results.nc").is_file():
        raise FileNotFoundError(f"{run} holds no results.nc: a movie needs a pressure run")
    path = run / "movie.mp4" if path is None else Path(path)
    with xr.open_dataset(run / "results.nc") as pressure:
        dic, comp = _open(run / "dic.nc"), _open(run / "compaction.nc")
        try:
            speed_max = 1.0
            if dic is not None and "vx" in dic:
                speed = np.hypot(dic["vx"].values, dic["vy"].values)
                speed_max = float(np.nanpercentile(speed, 99.5)) if np.isfinite(speed).any() else 1.0
            from tqdm.auto import tqdm

            frames = (_frame(pressure, k, dic, comp, max(speed_max, 1e-9))
                      for k in tqdm(range(pressure.sizes["time"]), disable=not progress,
                                    desc="movie", unit="frame"))
            return _write(frames, path, fps)
        finally:
            for ds in (dic, comp):
                if ds is not None:
                    ds.close()


def _write(frames, path: Path, fps: float) -> Path:
    """H.264 through the ffmpeg that ``imageio-ffmpeg`` ships, fed raw RGB frames."""
    import subprocess

    first = next(frames)
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return _write_gif([first, *frames], path.with_suffix(".gif"), fps)
    height, width = first.shape[:2]
    path = path.with_suffix(".mp4")
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264",
           "-pix_fmt", "yuv420p", "-crf", "20", str(path)]
    # stderr to a file, not a pipe: a full pipe would stall ffmpeg while frames go in
    with open(path.with_suffix(".log"), "wb") as log:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=log)
        try:
            proc.stdin.write(first.tobytes())
            for frame in frames:
                proc.stdin.write(frame.tobytes())
        finally:
            proc.stdin.close()
            code = proc.wait()
    message = path.with_suffix(".log").read_text(errors="replace").strip()
    path.with_suffix(".log").unlink(missing_ok=True)
    if code != 0:
        raise OSError(f"ffmpeg could not write {path}: {message or f'exit code {code}'}")
    return path


def _write_gif(frames: list, path: Path, fps: float) -> Path:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
