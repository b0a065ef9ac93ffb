"""GenAD: the whole network, from the six camera images to agent futures and the ego plan.

Data flow for a batch of B samples with F frames (previous keyframes oldest first, the current one last):

1. backbone + FPN on every image → (B, 6, D, h, w) per frame;
2. BEV encoder: the previous frames under ``no_grad`` in eval mode (their BEV only feeds the temporal
   self-attention of the next frame), or a cached previous BEV instead (``forward(prev_bev=…)``, F = 1), then
   the current frame with gradients → BEV (B, bev_h·bev_w, D);
3. agent decoder → boxes and agent tokens; map decoder → polylines and map point tokens;
4. scene interaction: agent-mode tokens + the ego token, ego–agent self-attention, instance→map
   cross-attention → instance states (B, N, 2D), N = A·M + 1 (the ego is the last row);
5. trajectory prior (VAE): the posterior from the states and the ground-truth futures in training, the
   prior at inference;
6. latent generation: a GRU over T steps in the latent space, waypoint decoders → agent and ego offsets.

With ``batch.targets`` the forward pass also computes every loss (the trajectory posterior needs the
detection assignment, so losses cannot be separated from the forward pass); ``output.loss`` is their sum.
Everything is in the current keyframe's ego frame, metres.
"""
from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import nn

from genad_model.backbone import ImageBackbone
from genad_model.batch import Batch
from genad_model.bev_encoder import BEVEncoder
from genad_model.bev_heatmap import BEVHeatmapHead
from genad_model.box_coding import decode_boxes
from genad_model.config import GenADConfig
from genad_model.detection_head import AgentDecoder, DetectionOutput
from genad_model.future_labels import future_labels
from genad_model.losses.bev_heatmap import heatmap_loss, heatmap_targets
from genad_model.losses.detection import detection_loss
from genad_model.losses.kl import kl_loss
from genad_model.losses.map import map_loss
from genad_model.losses.motion import motion_loss
from genad_model.losses.planning import planning_loss
from genad_model.map_head import MapDecoder, MapOutput
from genad_model.scene_interaction import SceneInteraction
from genad_model.trajectory_generator import TrajectoryGenerator, TrajectoryOutput
from genad_model.trajectory_prior import PriorOutput, TrajectoryPrior


@dataclass(frozen=True)
class GenADOutput:
    """Everything the network produces for a batch.

    - ``bev``: (B, bev_h·bev_w, D) the current BEV, in the current ego frame (cache it and pass it as the next
      keyframe's ``prev_bev``);
    - ``detection`` / ``map``: per-decoder-layer outputs (see their dataclasses);
    - ``instance_state``: (B, N, 2D) map-aware instance tokens, row N−1 is the ego;
    - ``prior``: the latent distributions and the sample used (None without the trajectory prior);
    - ``trajectory``: agent / ego per-step offsets and mode logits;
    - ``plan_xy``: (B, T, 2) the ego origin's future positions for each sample's command (m, ego frame);
    - ``losses``: named weighted loss terms when the batch carries targets, else an empty dict.
    """

    bev: torch.Tensor
    detection: DetectionOutput
    map: MapOutput
    instance_state: torch.Tensor
    prior: PriorOutput | None
    trajectory: TrajectoryOutput
    plan_xy: torch.Tensor
    losses: dict[str, torch.Tensor]

    @property
    def agent_trajectories_xy(self) -> torch.Tensor:
        """(B, A, M, T, 2) absolute future centres of every agent query and mode (m, ego frame): the
        last detection layer's centre plus the cumulative offsets."""
        centres = decode_boxes(self.detection.box_codes[-1])[..., :2]
        return centres[:, :, None, None, :] + self.trajectory.agent_offsets.cumsum(dim=3)

    @property
    def loss(self) -> torch.Tensor:
        """The total loss (sum of the named weighted terms)."""
        if not self.losses:
            raise ValueError("no losses: the batch carried no targets")
        return torch.stack(list(self.losses.values())).sum()


class GenAD(nn.Module):
    """The GenAD network; ``GenAD(preset("tiny"))`` for CPU experiments."""

    def __init__(self, config: GenADConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = ImageBackbone(config.backbone, config.dim)
        self.bev_encoder = BEVEncoder(config)
        self.agent_decoder = AgentDecoder(config)
        self.map_decoder = MapDecoder(config)
        self.scene = SceneInteraction(config)
        self.prior = TrajectoryPrior(config) if config.trajectory.trajectory_prior else None
        self.generator = TrajectoryGenerator(config)
        self.bev_heatmap = BEVHeatmapHead(config) if config.loss.bev_heatmap > 0 else None

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 6, 3, H, W) normalised images → (B, 6, D, h, w) FPN features."""
        b, c = images.shape[:2]
        features = self.backbone(images.flatten(0, 1))
        return features.view(b, c, *features.shape[1:])

    def encode_bev(self, batch: Batch, prev_bev: torch.Tensor | None = None) -> torch.Tensor:
        """The current frame's BEV (B, bev_h·bev_w, D) in its own ego frame.

        Without ``prev_bev`` the previous frames 0 … F−2 run first, without gradients and in eval mode, each
        feeding its BEV to the next (frame 0 starts without a previous BEV whatever ``prev_valid[:, 0]`` says).
        With ``prev_bev`` (B, bev_h·bev_w, D), a cached BEV of the previous keyframe (an earlier ``out.bev``),
        the batch must hold one frame (F = 1): there is no history pass, and ``prev_valid[:, 0]`` /
        ``ego_motion[:, 0]`` say per sample whether it is valid and how the ego moved since (it is used
        detached, as the history pass would give it).

        Every frame f sees its own ego state ``batch.ego_state[:, f]`` (when ``bev.use_ego_status``). The history
        pass switches every submodule to eval and afterwards restores each one's own ``training`` flag, so a
        submodule the caller put in eval (e.g. a frozen backbone) stays in eval."""
        frames = batch.num_frames
        state = batch.ego_state
        if prev_bev is not None:
            if frames != 1:
                raise ValueError(f"prev_bev (a cached previous BEV) needs a single-frame batch (F = 1), got F = "
                                 f"{frames}: pass either the history frames or their cached BEV, not both")
            prev_bev = prev_bev.detach()
        elif frames > 1:
            with _eval_mode(self), torch.no_grad():
                for f in range(frames - 1):
                    features = self.image_features(batch.images[:, f])
                    prev_bev = self.bev_encoder(features, batch.ego2img[:, f], prev_bev, batch.prev_valid[:, f],
                                                batch.ego_motion[:, f], None if state is None else state[:, f])
        features = self.image_features(batch.images[:, -1])
        return self.bev_encoder(features, batch.ego2img[:, -1], prev_bev, batch.prev_valid[:, -1],
                                batch.ego_motion[:, -1], None if state is None else state[:, -1])

    def forward(self, batch: Batch, generator: torch.Generator | None = None,
                prev_bev: torch.Tensor | None = None) -> GenADOutput:
        """Run the network; with ``batch.targets`` also every loss.

        ``generator`` seeds the latent sampling (training posterior; prior at inference when
        ``trajectory.sample_at_inference``) where the batch has no ``sample_seeds`` (with them, each sample's
        noise comes from its own seed). ``prev_bev``
        (B, bev_h·bev_w, D): the previous keyframe's cached ``out.bev`` for a single-frame batch (see
        ``encode_bev``); feeding each keyframe's ``out.bev`` to the next one's forward gives, in eval mode, the
        same result as one forward over all frames."""
        cfg = self.config
        bev = self.encode_bev(batch, prev_bev)
        targets = batch.targets
        heatmap_logits = None
        if self.bev_heatmap is not None and (targets is not None or self.agent_decoder.from_heatmap):
            heatmap_logits = self.bev_heatmap(bev)
        detection = self.agent_decoder(bev, heatmap_logits)
        map_out = self.map_decoder(bev)
        agent_xy_m = decode_boxes(detection.box_codes[-1])[..., :2]
        map_points_m = map_out.points[-1]
        map_logits = map_out.cls_logits[-1]
        state = self.scene(detection.tokens, agent_xy_m.detach(), map_out.tokens, map_points_m.detach(),
                           map_logits.detach())

        losses: dict[str, torch.Tensor] = {}
        future = None
        assignments = None
        if targets is not None:
            det_losses, assignments = detection_loss(detection, targets, cfg)
            losses.update(det_losses)
            if self.bev_heatmap is not None:
                heatmap = heatmap_targets(targets.boxes, targets.labels, cfg.geometry, cfg.detection.num_classes)
                losses["bev.heatmap"] = cfg.loss.bev_heatmap * heatmap_loss(heatmap_logits, heatmap)
            losses.update(map_loss(map_out, targets, cfg))
            future = future_labels(assignments, targets, detection.tokens.shape[1], cfg)

        prior = None
        if self.prior is not None:
            prior = self.prior(state, future if self.training else None, generator=generator,
                               sample_seeds=batch.sample_seeds)
        trajectory = self.generator(state, None if prior is None else prior.z)

        if targets is not None:
            losses.update(motion_loss(trajectory, assignments, targets, cfg))
            losses.update(planning_loss(trajectory, batch.command, targets, detection.cls_logits[-1], agent_xy_m,
                                        map_logits, map_points_m, cfg))
            if prior is not None and prior.posterior_mu is not None:
                losses["kl"] = cfg.loss.kl * kl_loss(prior)

        commanded = trajectory.ego_offsets[torch.arange(batch.batch_size, device=bev.device), batch.command]
        return GenADOutput(bev=bev, detection=detection, map=map_out, instance_state=state, prior=prior,
                           trajectory=trajectory, plan_xy=commanded.cumsum(dim=1), losses=losses)


@contextmanager
def _eval_mode(module: nn.Module) -> Iterator[None]:
    """Every submodule of ``module`` in eval mode inside the block; each one's ``training`` flag restored after."""
    flags = [(m, m.training) for m in module.modules()]
    module.eval()
    try:
        yield
    finally:
        for m, flag in flags:
            m.training = flag


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (all, or only those with ``requires_grad``)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
