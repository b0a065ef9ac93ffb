"""The network's input: a batch of keyframes with their previous keyframes, and the training targets.

Frames and units: every geometric quantity is in the **current keyframe's ego frame** (x forward, y left,
z up, origin at the rear axle on the ground), metres, radians, m/s — except ``ego2img``, which maps each
frame's own ego frame to that frame's image pixels, ``ego_state``, each frame's kinematics in its own ego frame,
and ``ego_motion``, which relates consecutive frames.
Shapes use B batch, F frames (previous keyframes oldest first, the current keyframe last), C = 6 cameras
(VAD order, ``genad_data.classes.CAMERA_CHANNELS``), N_i boxes and V_i map elements of sample i.

The training issue fills this from the shards; tests build it from synthetic tensors
(``genad_model.synthetic_batch``).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import torch

NUM_CAMERAS = 6
EGO_STATE_DIM = 5   # vx, vy (m/s), ax, ay (m/s²), yaw rate (rad/s)


@dataclass(frozen=True)
class Targets:
    """Ground truth of the current keyframe (lists hold one tensor per sample).

    - ``boxes``: (N_i, 9) float — centre x, y, z (m; z of the box centre), size w, l, h (m), yaw (rad,
      counter-clockwise from +x), velocity vx, vy (m/s); a non-finite velocity is allowed: the detection loss then
      leaves out only that box's velocity channels (its centre, size and yaw are still regressed; matching never
      uses velocity).
    - ``labels``: (N_i,) long — index into ``genad_data.classes.DETECTION_CLASSES``.
    - ``agent_future_xy``: (N_i, T, 2) float — future box centres at t+0.5 … t+3 s minus the current centre (m).
    - ``agent_future_mask``: (N_i, T) bool — that future step is annotated.
    - ``map_points``: (V_i, P, 2) float — map polylines resampled to P points (m).
    - ``map_labels``: (V_i,) long — index into ``genad_data.classes.MAP_CLASSES``.
    - ``map_closed``: (V_i,) bool — the polyline is a closed ring (first point repeated last is not required).
    - ``ego_future_xy``: (B, T, 2) float — the ego origin at t+0.5 … t+3 s (m).
    - ``ego_future_mask``: (B, T) bool.
    """

    boxes: list[torch.Tensor]
    labels: list[torch.Tensor]
    agent_future_xy: list[torch.Tensor]
    agent_future_mask: list[torch.Tensor]
    map_points: list[torch.Tensor]
    map_labels: list[torch.Tensor]
    map_closed: list[torch.Tensor]
    ego_future_xy: torch.Tensor
    ego_future_mask: torch.Tensor

    def to(self, device: torch.device | str) -> Targets:
        def move(value):
            if isinstance(value, list):
                return [v.to(device) for v in value]
            return value.to(device)
        return Targets(**{f.name: move(getattr(self, f.name)) for f in fields(self)})


@dataclass(frozen=True)
class Batch:
    """Network input for B samples.

    - ``images``: (B, F, C, 3, H, W) float — normalised RGB ((x/255 − mean)/std), zero-padded to H × W.
    - ``ego2img``: (B, F, C, 4, 4) float — frame f's ego frame → pixels of the network input (intrinsics
      already scaled to H × W): ``[u·d, v·d, d, 1]ᵀ = ego2img @ [x, y, z, 1]ᵀ``.
    - ``ego_motion``: (B, F, 3) float — (x m, y m, yaw rad) of frame f's ego pose in frame f−1's ego frame;
      row 0 relates frame 0 to the keyframe of a cached previous BEV (``GenAD.forward(prev_bev=…)``) and is
      unused without one.
    - ``prev_valid``: (B, F) bool — frame f has a previous frame in the same scene whose BEV it may use; where
      False, the temporal self-attention of frame f starts without a previous BEV. Row 0 says whether the cached
      ``prev_bev`` is valid for that sample; without a cached BEV frame 0 never has one (row 0 is ignored and
      is normally False).
    - ``command``: (B,) long — 0 right, 1 left, 2 straight (``genad_data.shards.schema.COMMANDS``).
    - ``ego_state``: (B, F, 5) float or None — one row per frame, history frames included: (vx, vy) m/s,
      (ax, ay) m/s², yaw rate rad/s, each in that frame's **own** ego frame; used (and then required) only when
      ``BEVEncoderConfig.use_ego_status``.
    - ``targets``: the training targets or None at inference.
    - ``sample_seeds``: (B,) int64 or None — one seed per sample (e.g. keyed by seed, epoch and sample index).
      When given, the latent noise ε of sample b is drawn from ``torch.Generator().manual_seed(sample_seeds[b])``
      on the CPU, so it does not depend on which samples share its batch or process (a DDP run draws what one
      process would); the caller should make the seeds differ between epochs. None: ε from ``GenAD.forward``'s
      ``generator`` (or the global RNG).
    """

    images: torch.Tensor
    ego2img: torch.Tensor
    ego_motion: torch.Tensor
    prev_valid: torch.Tensor
    command: torch.Tensor
    ego_state: torch.Tensor | None = None
    targets: Targets | None = None
    sample_seeds: torch.Tensor | None = None

    def __post_init__(self) -> None:
        b, f, c = self.images.shape[:3]
        if self.images.dim() != 6 or c != NUM_CAMERAS or self.images.shape[3] != 3:
            raise ValueError(f"images must be (B, F, {NUM_CAMERAS}, 3, H, W), got {tuple(self.images.shape)}")
        expected = {"ego2img": (b, f, c, 4, 4), "ego_motion": (b, f, 3), "prev_valid": (b, f), "command": (b,)}
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"{name} must have shape {shape} for images {tuple(self.images.shape)}, got {got}")
        if self.ego_state is not None and tuple(self.ego_state.shape) != (b, f, EGO_STATE_DIM):
            raise ValueError(f"ego_state must have shape ({b}, {f}, {EGO_STATE_DIM}) (B, F, vx vy ax ay yaw rate) "
                             f"for images {tuple(self.images.shape)}, got {tuple(self.ego_state.shape)}")
        seeds = self.sample_seeds
        if seeds is not None and (tuple(seeds.shape) != (b,) or seeds.dtype != torch.int64):
            raise ValueError(f"sample_seeds must be ({b},) int64 (one seed per sample), "
                             f"got {tuple(seeds.shape)} {seeds.dtype}")

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    @property
    def num_frames(self) -> int:
        return self.images.shape[1]

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            images=self.images.to(device), ego2img=self.ego2img.to(device), ego_motion=self.ego_motion.to(device),
            prev_valid=self.prev_valid.to(device), command=self.command.to(device),
            ego_state=None if self.ego_state is None else self.ego_state.to(device),
            targets=None if self.targets is None else self.targets.to(device),
            sample_seeds=None if self.sample_seeds is None else self.sample_seeds.to(device))
