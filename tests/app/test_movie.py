"""The movie of a short run opens and has one video frame per stored pressure frame."""

from __future__ import annotations

import pytest

from pde_granular.app.cli import main
from pde_granular.app.pipeline import run_scene
from pde_granular.app.scenes import load_scene

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")

SMALL_VIRTUAL = {"cell__length": 0.2, "cell__width": 0.1, "cell__spacing": 0.005,
                 "cell__pixel_size": 0.0025, "time__n_frames": 6, "analyses__subset_radius": 6,
                 "analyses__subset_step": 4, "analyses__figures": False,
                 # the forward model's former rheology (full α_B after 10 ms), on which
                 # these few frames grow a channel
                 "virtual__fluidisation_time": 0.01, "virtual__mobility": 1e-6}


def test_movie_of_a_short_run(tmp_path, capsys):
    out = tmp_path / "run"
    run_scene(load_scene(None, **SMALL_VIRTUAL), out, progress=False)
    assert main(["movie", str(out)]) == 0
    assert "movie.mp4" in capsys.readouterr().out
    n_frames, _ = imageio_ffmpeg.count_frames_and_secs(str(out / "movie.mp4"))
    assert n_frames == 6
    # decoded independently of the writer: the frames differ (the channel grows)
    import subprocess

    import numpy as np

    raw = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i",
                          str(out / "movie.mp4"), "-f", "rawvideo", "-pix_fmt", "gray", "-"],
                         capture_output=True, check=True).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(6, -1)
    assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 0.1


def test_movie_needs_a_pressure_run(tmp_path, capsys):
    assert main(["movie", str(tmp_path)]) == 2
    assert "no results.nc" in capsys.readouterr().err
