"""High-speed camera recordings: written in each format, read back, run from a scene."""

import json

import numpy as np
import pytest
import xarray as xr

from recordings import write_cine, write_photron, write_video
from trackers import FrameSource, packing_region, pixel_size_from_image

pytestmark = pytest.mark.filterwarnings("ignore:Not 12bit image")

RNG = np.random.default_rng(0)
FILM16 = RNG.integers(0, 4096, (6, 12, 20)).astype(np.uint16)  # 12-bit data in 16 bits
FILM8 = RNG.integers(0, 256, (6, 12, 20)).astype(np.uint8)

WRITERS = {
    "photron": lambda d, f, fps: write_photron(d / "rec", f, fps, bit_depth=f.dtype.itemsize * 8),
    "photron-mraw": lambda d, f, fps: write_photron(d / "rec", f, fps,
                                                    bit_depth=f.dtype.itemsize * 8).with_suffix(".mraw"),
    "cine": lambda d, f, fps: write_cine(d / "rec.cine", f, fps, 12 if f.dtype == np.uint16 else None),
    "video": lambda d, f, fps: write_video(d / "rec.mkv", f, fps),
}


@pytest.mark.parametrize("kind", list(WRITERS))
@pytest.mark.parametrize("film", [FILM8, FILM16], ids=["8bit", "16bit"])
def test_recordings_read_back_exactly_with_their_frame_rate(tmp_path, kind, film):
    path = WRITERS[kind](tmp_path, film, 2500)
    src = FrameSource(path)
    assert len(src) == film.shape[0] and src.shape == film.shape[1:]
    assert src.dtype == film.dtype
    assert src.frame_interval == pytest.approx(1 / 2500, rel=1e-9)
    for k in (0, 3, 5, 2):  # out of order: random access
        raw = src.raw(k)
        assert raw.dtype == film.dtype
        np.testing.assert_array_equal(raw, film[k])
        np.testing.assert_array_equal(src[k], film[k].astype(float))
    if kind != "video" and film.dtype == np.uint16:
        assert src.bit_depth == 12  # from the header: values above 4095 would be an error


def test_photron_frames_are_read_lazily_and_damage_is_named(tmp_path):
    header = write_photron(tmp_path / "rec", FILM16, 1000)
    src = FrameSource(header)
    assert isinstance(src._array, np.memmap)  # frames stay on disk until asked for
    raw_file = header.with_suffix(".mraw")
    raw_file.write_bytes(raw_file.read_bytes()[: FILM16[0].nbytes * 3])
    with pytest.raises(ValueError, match="truncated|cannot read"):
        FrameSource(header)
    alone = tmp_path / "alone.mraw"
    alone.write_bytes(b"\0" * 100)
    with pytest.raises(FileNotFoundError, match="no header"):
        FrameSource(alone)
    with pytest.raises(ValueError, match="not a film this reader knows"):
        (tmp_path / "notes.txt").write_text("x")
        FrameSource(tmp_path / "notes.txt")


def test_tiff_and_folder_have_no_frame_interval_unless_written(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "plain.tif", FILM8, photometric="minisblack")
    assert FrameSource(tmp_path / "plain.tif").frame_interval is None
    tifffile.imwrite(tmp_path / "ij.tif", FILM8, imagej=True, metadata={"finterval": 0.002})
    assert FrameSource(tmp_path / "ij.tif").frame_interval == pytest.approx(0.002)


def test_packing_region_and_pixel_size_from_frame_0():
    image = np.full((50, 120), 20.0)  # dark walls around the packing
    packing = np.random.default_rng(1).uniform(150, 200, (40, 100))
    packing[np.random.default_rng(2).random(packing.shape) < 0.1] = 15.0  # black tracers
    image[4:44, 10:110] = packing
    region = packing_region(image)
    assert (region.row_start, region.row_stop, region.col_start, region.col_stop) == (4, 44, 10, 110)
    assert region.inlet_col == 10 and not region.is_whole(image.shape)
    # the edges are located to a fraction of a pixel: the textured packing's own
    # border columns move them by a few thousandths of a pixel
    assert pixel_size_from_image(image, 0.07) == pytest.approx(0.07 / 100, rel=1e-3)
    assert packing_region(packing).is_whole(packing.shape)


@pytest.fixture(scope="module")
def virtual_film(tmp_path_factory):
    """Frames of a small realistic virtual experiment, 43 x 86 px at 0.7 mm/px."""
    from pde_granular.virtual.camera import Camera
    from pde_granular.virtual.experiment import run_virtual_experiment

    out = tmp_path_factory.mktemp("film")
    ex = run_virtual_experiment(out, p_in=100e3, n_frames=8, length=0.06, width=0.03,
                                spacing=3e-3, pixel_size=0.7e-3, camera=Camera(), seed=1,
                                keep_frames=True, write_frames=False, progress=False,
                                # the forward model's former mobility ramp: a channel
                                # grows within these 8 frames
                                mobility=1e-6, fluidisation_time=0.01, open_fraction=0.2)
    assert ex.channel_masks[-1].any()
    return ex.frames


SCENE = """
[scene]
name = "recording"
[cell]
length = 0.06
width = 0.03
spacing = 0.003
{pixel_size}
[injection]
p_in = 100e3
[time]
n_frames = 8
[frames]
source = "images"
path = "{path}"
[analyses]
laplace = false
profiles = false
figures = false
"""


@pytest.mark.parametrize("kind", ["photron", "cine", "video"])
def test_a_recording_runs_from_a_scene_with_its_own_frame_interval(tmp_path, virtual_film, kind):
    from pde_granular.app.cli import main

    path = WRITERS[kind](tmp_path, virtual_film, 2000)
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(pixel_size="", path=path.name))
    out = tmp_path / "out"
    assert main(["run", str(scene), "--output", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out / "results.nc") as ds:
        # 2000 frames/s from the file, not the scene default of 1 ms
        np.testing.assert_allclose(ds["time"].values, np.arange(8) * 5e-4, rtol=1e-9, atol=1e-12)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    assert manifest["scene"]["time"]["frame_interval"] == pytest.approx(5e-4)
    assert manifest["scene"]["cell"]["pixel_size"] == pytest.approx(0.06 / 86)


def test_a_wrong_pixel_size_is_reported_before_any_work(tmp_path, virtual_film, capsys):
    from pde_granular.app.cli import main

    path = write_photron(tmp_path / "rec", virtual_film, 1000, bit_depth=8)
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(pixel_size="pixel_size = 0.001", path=path.name))
    out = tmp_path / "out"
    assert main(["run", str(scene), "--output", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "pixel_size = 0.001 m/px disagrees with the film" in err and "86 px" in err
    assert not out.exists()  # nothing was started
    # within the tolerance it runs
    scene.write_text(SCENE.format(pixel_size="pixel_size = 0.00071", path=path.name))
    from pde_granular.app.scenes import load_scene

    assert load_scene(scene).cell.pixel_size == 0.00071


def test_a_film_larger_than_the_packing_runs_through_its_window(tmp_path, virtual_film):
    """The same film inside a picture of the cell's frame, shifted by a known offset:
    the run finds the packing, reads its window and gives the unpadded film's results."""
    import tifffile

    from pde_granular.app.cli import main

    rng = np.random.default_rng(5)
    n, rows, cols = virtual_film.shape
    top, left = 9, 14  # the packing's offset in the picture [px]
    picture = np.clip(55 + 12 * rng.standard_normal((n, rows + top + 6, cols + left + 11)),
                      0, 255).astype(np.uint8)
    picture[:, :, :left - 4] = 10  # the dark inlet chamber
    picture[:, top:top + rows, left:left + cols] = virtual_film
    results = {}
    for name, film in (("packing", virtual_film), ("picture", picture)):
        path = tmp_path / f"{name}.tif"
        tifffile.imwrite(path, film, photometric="minisblack")
        scene = tmp_path / f"{name}.toml"
        scene.write_text(SCENE.format(pixel_size="", path=path.name))
        out = tmp_path / name
        assert main(["run", str(scene), "--output", str(out), "--no-progress"]) == 0
        with xr.open_dataset(out / "results.nc") as ds:
            results[name] = ds.load()
        manifest = json.loads((out / "manifest.json").read_text())
        # 86 columns; the edges located to a fifth of a pixel each
        assert manifest["scene"]["cell"]["pixel_size"] == pytest.approx(0.06 / 86, rel=5e-3)
    packing, framed = results["packing"], results["picture"]
    assert framed["pressure"].shape == packing["pressure"].shape
    np.testing.assert_array_equal(framed["channel_mask"].values, packing["channel_mask"].values)
    assert packing["channel_mask"].values[-1].any()
    np.testing.assert_allclose(framed["pressure"].values, packing["pressure"].values,
                               rtol=0, atol=1e-6 * 100e3)
    assert float(np.abs(packing["pressure"].values).max()) > 0
