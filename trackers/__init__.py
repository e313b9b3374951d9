"""py-pde tracker plugins and the image analyses they run frame by frame."""

from .channel_mask import ChannelMaskTracker, masks_on_grid
from .storage import PressureStorageTracker

__all__ = [
    "ChannelMaskTracker",
    "PressureStorageTracker",
    "masks_on_grid",
]
