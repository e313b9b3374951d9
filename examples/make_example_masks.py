"""Write the small folder of channel masks used by ``scenes/pressure_from_masks.toml``.

The masks are binary TIFF images ``[row, col] = [y, x]`` spanning the packing, as a
segmentation of a real film would give them (1 = channel). Run from this folder:

    python make_example_masks.py
"""

from pathlib import Path

import numpy as np
import tifffile

from pde_granular import HeleShawCell
from pde_granular.virtual.fingers import growing_finger_masks


def main(folder: Path = Path(__file__).parent / "data" / "masks", n_frames: int = 60) -> None:
    cell = HeleShawCell(length=0.35, width=0.16, spacing=2.5e-3)
    grid_masks = growing_finger_masks(cell.shape, n_frames, advance=1.5, seed=3)
    folder.mkdir(parents=True, exist_ok=True)
    for k, mask in enumerate(grid_masks):
        # two pixels per grid cell, image layout [y, x]
        image = np.kron(mask.T, np.ones((2, 2), dtype=np.uint8)) * 255
        tifffile.imwrite(folder / f"mask_{k:04d}.tif", image.astype(np.uint8), compression="zlib")


if __name__ == "__main__":
    main()
