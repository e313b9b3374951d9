"""The movie of a short run opens and has one video frame per stored pressure frame."""

from __future__ import annotations

import pytest

from pde_granular.app.cli import main
from pde_granular.app.pipeline import run_scene
from pde_granular.app.scenes import load_scene

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")

SMALL_VIRTUAL = {"cell__length": 0.2, "cell__width": 0.1, "cell__spacing": 0.005,
                 "cell__pixel_size": 0.0025, "time__n_frames": 6, "analyses__subset_radius": 6,
                 "analyses__subset_step": 4, "analyses__figures": False}


def test_movie_of_a_short_run(tmp_path, capsys):
    out = tmp_path / "run"
    run_scene(load_scene(None, **SMALL_VIRTUAL), out, progress=False)
    assert main(["movie", str(out)]) == 0
    assert "movie.mp4" in capsys.readouterr().out
    reader = imageio_ffmpeg.read_frames(str(out / "movie.mp4"))
    meta = next(reader)
    frames = list(reader)
    assert len(frames) == 6
    width, height = meta["size"]
    assert len(frames[0]) == width * height * 3
    # the frames differ: the channel grows and the beads move
    assert frames[0] != frames[-1]


def test_movie_needs_a_pressure_run(tmp_path, capsys):
    assert main(["movie", str(tmp_path)]) == 2
    assert "no results.nc" in capsys.readouterr().err
