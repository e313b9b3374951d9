"""py-pde tracker plugins and the image analyses they run frame by frame.

Every tracker is a thin shell around pure functions that can be called on their own
from a notebook: segmentation, DIC, strains, compaction zone, coupling and pattern
analyses.
"""

from .analysis_trackers import CompactionTracker, PressureAnalysisTracker
from .calibration import PackingRegion, packing_region, pixel_size_from_image
from .channel_mask import ChannelMaskTracker, masks_on_grid
from .compaction import (
    compacted_zone,
    compaction_from_dataset,
    compaction_time,
    front_depth,
    front_speed,
    mean_front_speed,
    zone_area,
)
from .dic import correlate
from .checkpoint import CheckpointTracker
from .dic_replay import DICReplayTracker
from .dic_tracker import DICSequence, DICTracker, StrainTracker, run_dic
from .displacement import LagrangianAccumulator
from .frames import FrameSource
from .coupling import (
    BinghamFit,
    bingham_fit,
    direction_correlation,
    front_region,
    interpolate_to_points,
    mean_direction_correlation,
    rheology_dataset,
    rheology_from_datasets,
    speed_noise_floor,
    transverse_velocity_profile,
    velocity_profile_ahead,
)
from .progress import FrameProgressTracker
from .patterns import (
    box_counting_dimension,
    channel_length,
    channel_tip,
    finger_count,
    patterns_from_dataset,
)
from .segmentation import channel_area, segment_channel, segment_channels
from .storage import PressureStorageTracker
from .strain import green_lagrange_strain
from .velocity import VelocityTracker, dic_velocity_on_grid

__all__ = [
    "BinghamFit",
    "ChannelMaskTracker",
    "CheckpointTracker",
    "CompactionTracker",
    "DICReplayTracker",
    "DICSequence",
    "DICTracker",
    "FrameProgressTracker",
    "FrameSource",
    "LagrangianAccumulator",
    "PackingRegion",
    "StrainTracker",
    "VelocityTracker",
    "PressureAnalysisTracker",
    "PressureStorageTracker",
    "bingham_fit",
    "channel_area",
    "box_counting_dimension",
    "channel_length",
    "channel_tip",
    "compacted_zone",
    "compaction_from_dataset",
    "compaction_time",
    "correlate",
    "dic_velocity_on_grid",
    "direction_correlation",
    "finger_count",
    "front_depth",
    "front_region",
    "front_speed",
    "green_lagrange_strain",
    "interpolate_to_points",
    "masks_on_grid",
    "mean_direction_correlation",
    "mean_front_speed",
    "packing_region",
    "patterns_from_dataset",
    "pixel_size_from_image",
    "rheology_from_datasets",
    "rheology_dataset",
    "speed_noise_floor",
    "run_dic",
    "segment_channel",
    "segment_channels",
    "transverse_velocity_profile",
    "velocity_profile_ahead",
    "zone_area",
]
