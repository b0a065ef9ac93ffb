"""What the shard loader needs to know about the network: history length, input size, BEV range, map points."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_data.shards.schema import NUM_FUTURE
from genad_model.config import GenADConfig

HistoryPad = Literal["invalid", "duplicate"]


@dataclass(frozen=True)
class DataConfig:
    """Loader settings; build it with :meth:`from_model`.

    - ``history_frames``: previous keyframes per sample; a sample has F = ``history_frames + 1`` frames, oldest
      first, the current keyframe last.
    - ``image_hw``: network input (H, W) in pixels; each image is resized to width W (keeping its aspect) and
      zero-padded at the bottom (and right) to H × W.
    - ``x_range_m`` / ``y_range_m``: the model's BEV patch in the current ego frame (rear axle, x forward, y left),
      metres; boxes outside are dropped and the map is cut to it.
    - ``map_points``: P points per map element.
    - ``train``: photometric distortion (if ``photometric``) and a random choice of ``history_frames`` of the
      previous ``history_pool`` keyframes (sorted in time), as upstream; otherwise the immediately previous ones.
    - ``history_pad``: frames missing at the start of a scene. ``"invalid"``: the current frame's images, no
      previous BEV (``prev_valid`` False for the next frame); ``"duplicate"`` (upstream): a copy of the oldest
      frame present, treated as the same scene with zero ego motion.
    """

    history_frames: int
    image_hw: tuple[int, int]
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    map_points: int
    train: bool
    num_detection_classes: int = len(DETECTION_CLASSES)
    num_map_classes: int = len(MAP_CLASSES)
    future_steps: int = NUM_FUTURE
    photometric: bool = True
    history_pool: int = 3
    history_pad: HistoryPad = "invalid"

    def __post_init__(self) -> None:
        if self.history_frames < 0:
            raise ValueError(f"DataConfig.history_frames must be >= 0, got {self.history_frames}")
        if self.train and self.history_pool < self.history_frames:
            raise ValueError(f"DataConfig.history_pool ({self.history_pool}) must be >= history_frames "
                             f"({self.history_frames})")
        if self.history_pad not in ("invalid", "duplicate"):
            raise ValueError(f"DataConfig.history_pad must be 'invalid' or 'duplicate', got {self.history_pad!r}")
        if len(self.image_hw) != 2 or min(self.image_hw) < 1:
            raise ValueError(f"DataConfig.image_hw must be (H, W) > 0, got {self.image_hw}")
        for name in ("x_range_m", "y_range_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"DataConfig.{name} must be (low, high) with low < high, got {(lo, hi)}")
        if self.map_points < 2:
            raise ValueError(f"DataConfig.map_points must be >= 2, got {self.map_points}")
        if self.future_steps != NUM_FUTURE:
            raise ValueError(f"DataConfig.future_steps must be the shards' {NUM_FUTURE} future steps, "
                             f"got {self.future_steps}")

    @property
    def frames(self) -> int:
        """F: frames per sample (previous keyframes and the current one)."""
        return self.history_frames + 1

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the BEV patch, ego frame, metres."""
        return self.x_range_m[0], self.y_range_m[0], self.x_range_m[1], self.y_range_m[1]

    @classmethod
    def from_model(cls, cfg: GenADConfig, train: bool, **overrides) -> DataConfig:
        """The loader settings of a network configuration (``overrides``: photometric, history_pool, history_pad)."""
        geo = cfg.geometry
        return cls(history_frames=cfg.history_frames, image_hw=tuple(geo.image_hw), x_range_m=tuple(geo.x_range_m),
                   y_range_m=tuple(geo.y_range_m), map_points=cfg.map.points, train=train,
                   num_detection_classes=cfg.detection.num_classes, num_map_classes=cfg.map.num_classes,
                   future_steps=cfg.trajectory.steps, **overrides)
