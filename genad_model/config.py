"""Configuration of the GenAD network: frozen dataclasses and the three presets ``paper``, ``official``, ``tiny``.

Frames and units: the network works in the current keyframe's **ego frame** (x forward, y left, z up,
origin at the rear axle on the ground), metres, radians, seconds. The BEV grid covers ``x_range_m`` by
``y_range_m``; BEV rows index x (forward), columns index y (left), so a BEV map is ``(B, C, bev_h, bev_w)``
with ``bev_h`` cells along x. Normalised BEV coordinates ``(u, v)`` in [0, 1] are ``u`` along y (columns,
the image-x axis of ``grid_sample``) and ``v`` along x (rows).

The upstream GenAD code works in the LiDAR frame (x right, y forward) with the same 30 m × 60 m extent;
``docs/model.md`` lists how the presets map onto it and where the official code differs from the paper.
"""
from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal, Union, get_args, get_origin, get_type_hints

from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES


@dataclass(frozen=True)
class GeometryConfig:
    """The perception range and the BEV grid, ego frame, metres."""

    x_range_m: tuple[float, float] = (-30.0, 30.0)   # forward
    y_range_m: tuple[float, float] = (-15.0, 15.0)   # left
    z_range_m: tuple[float, float] = (-0.5, 3.5)     # up, from the ground under the rear axle
    bev_h: int = 100        # cells along x
    bev_w: int = 100        # cells along y
    image_hw: tuple[int, int] = (384, 640)   # network input size (padded), pixels
    pillar_heights: int = 4                  # Z anchors per BEV cell for spatial cross-attention

    @property
    def cell_x_m(self) -> float:
        return (self.x_range_m[1] - self.x_range_m[0]) / self.bev_h

    @property
    def cell_y_m(self) -> float:
        return (self.y_range_m[1] - self.y_range_m[0]) / self.bev_w


@dataclass(frozen=True)
class BackboneConfig:
    """Image backbone (ResNet, torchvision layout) and its one-level FPN neck."""

    depth: Literal["tiny", 18, 34, 50] = 50
    frozen_stages: int = 1            # stem + layer1 get no gradient (as the paper / official code)
    frozen_batchnorm: bool = True     # every BatchNorm with fixed statistics and affine parameters
    out_stage: int = 4                # use the output of layer4 (C5, stride 32); 3 → C4 (stride 16)
    pretrained_path: str | None = None   # a local torchvision-format state dict; nothing is downloaded


@dataclass(frozen=True)
class BEVEncoderConfig:
    """BEVFormer-style encoder: temporal self-attention, spatial cross-attention, FFN (post-norm)."""

    layers: int = 3
    heads: int = 8
    ffn_dim: int = 512
    tsa_points: int = 4               # sampling points per head in temporal self-attention
    sca_points_per_anchor: int = 2    # sampling points per Z anchor in spatial cross-attention
    dropout: float = 0.1
    use_ego_status: bool = False      # add an MLP of the ego state to every BEV query (official: on, via can_bus)
    ego_state_dim: int = 5            # (vx, vy, ax, ay, yaw rate): ego frame, m/s, m/s², rad/s


@dataclass(frozen=True)
class DetectionConfig:
    """Agent queries decoded to 3D boxes (10 classes, box and velocity)."""

    queries: int = 300
    layers: int = 3
    heads: int = 8
    points: int = 4                   # deformable sampling points per head on the BEV
    ffn_dim: int = 512
    dropout: float = 0.1
    num_classes: int = len(DETECTION_CLASSES)
    # "learned": GenAD's learned query table. "heatmap" (not GenAD; needs loss.bev_heatmap > 0): each query starts
    # at one of the top-`queries` peaks of the BEV centre heatmap (TransFusion style, genad_model.bev_heatmap)
    query_init: Literal["learned", "heatmap"] = "learned"


@dataclass(frozen=True)
class MapConfig:
    """Map instance × point queries decoded to polylines."""

    instances: int = 100
    points: int = 20
    layers: int = 3
    heads: int = 8
    sample_points: int = 4
    ffn_dim: int = 512
    dropout: float = 0.1
    num_classes: int = len(MAP_CLASSES)


@dataclass(frozen=True)
class InteractionConfig:
    """Instance-centric scene representation: ego–agent self-attention and instance→map cross-attention."""

    ego_agent_layers: int = 3
    map_layers: int = 3
    heads: int = 8
    ffn_dim: int = 512
    dropout: float = 0.1
    ego_agent_interaction: bool = True   # False: the paper's "w/o E→A" (ego and agents cannot attend to each other)
    map_score_threshold: float = 0.5     # map instances below this class probability are not attended to
    map_radius_m: float = 15.0           # an instance attends to map elements whose nearest point is this close


@dataclass(frozen=True)
class TrajectoryConfig:
    """Trajectory prior (VAE) and latent future generation (GRU) with the waypoint decoders."""

    modes: int = 6                    # agent trajectory modes
    steps: int = 6                    # future steps, 0.5 s apart
    ego_modes: int = 3                # one per driving command (right, left, straight)
    latent_dim: int = 512
    per_instance_latent: bool = True  # paper: a Gaussian per instance; official: one per scene (mean-pooled)
    gru_hidden: int = 512
    gru_layers: int = 1               # gru_layers × gru_hidden must equal the instance state size (2 × dim)
    decoder_hidden: int = 1024        # waypoint MLP hidden width
    log_sigma_clamp: float = 5.0
    trajectory_prior: bool = True     # TPM; False: no VAE, the generator starts from the instance state alone
    latent_generation: bool = True    # LFTG; False: one MLP decodes all steps at once, no GRU
    sample_at_inference: bool = False  # False: use the prior mean; True: sample p(z|I) with the given seed


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and matching costs.

    Every default is the official config's weight on the same normaliser, except ``plan_reg``: genad's
    ``plan.reg`` is a masked mean over the commanded mode's annotated (step, coordinate) elements, upstream's a mean
    over all 3 command modes × T steps × 2 (the other modes contribute zeros), a third of genad's. The
    official-equivalent weight is therefore 1/3 (set by the ``official`` preset; equal to upstream when every step
    is annotated); the default 1.0 (``paper``, ``tiny``) weights the commanded-mode mean by 1.
    """

    det_cls: float = 2.0
    det_box: float = 0.25
    det_code_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
    det_match_cls: float = 2.0
    det_match_box: float = 0.25
    map_cls: float = 2.0
    map_pts: float = 1.0
    map_dir: float = 0.005
    map_match_cls: float = 2.0
    map_match_pts: float = 1.0
    motion_reg: float = 0.2
    motion_cls: float = 0.2
    plan_reg: float = 1.0             # on the commanded-mode mean; 1/3 is upstream's effective weight
    plan_boundary: float = 1.0
    plan_collision: float = 1.0
    plan_direction: float = 0.5
    kl: float = 1.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    plan_boundary_margin_m: float = 1.0
    plan_collision_margin_m: tuple[float, float] = (3.0, 1.5)   # (longitudinal x, lateral y), ego frame
    plan_collision_radius_m: float = 3.0
    plan_direction_radius_m: float = 2.0
    score_threshold: float = 0.5      # predicted agents / map elements used by the planning losses
    bev_heatmap: float = 0.0          # not GenAD: an auxiliary BEV centre-heatmap loss (genad_model.bev_heatmap); 0: off


@dataclass(frozen=True)
class GenADConfig:
    """The whole network. ``dim`` is the token width; the instance state is ``2 * dim``."""

    name: str = "paper"
    dim: int = 256
    history_frames: int = 2           # previous keyframes whose BEV feeds temporal self-attention
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    bev: BEVEncoderConfig = field(default_factory=BEVEncoderConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    map: MapConfig = field(default_factory=MapConfig)
    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        t = self.trajectory
        if t.gru_layers * t.gru_hidden != 2 * self.dim:
            raise ValueError(f"trajectory.gru_layers × gru_hidden ({t.gru_layers} × {t.gru_hidden}) must equal "
                             f"the instance state size 2 × dim = {2 * self.dim}")
        if self.dim % self.bev.heads or self.dim % self.detection.heads or self.dim % self.interaction.heads:
            raise ValueError(f"dim {self.dim} must be divisible by every attention head count")
        if self.detection.query_init == "heatmap":
            if self.loss.bev_heatmap <= 0:
                raise ValueError("detection.query_init = 'heatmap' starts the agent queries at the BEV heatmap's "
                                 "peaks, which needs the heatmap head: set loss.bev_heatmap > 0 (e.g. 1.0)")
            peaks = self.detection.num_classes * self.geometry.bev_h * self.geometry.bev_w
            if self.detection.queries > peaks:
                raise ValueError(f"detection.queries ({self.detection.queries}) exceeds the BEV heatmap's "
                                 f"classes × cells ({peaks})")

    def replace(self, **changes) -> GenADConfig:
        """A copy with top-level fields replaced; nested ones via e.g. ``trajectory=dataclasses.replace(...)``."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> GenADConfig:
        nested = {"geometry": GeometryConfig, "backbone": BackboneConfig, "bev": BEVEncoderConfig,
                  "detection": DetectionConfig, "map": MapConfig, "interaction": InteractionConfig,
                  "trajectory": TrajectoryConfig, "loss": LossConfig}
        kwargs = {}
        for key, value in data.items():
            if key in nested:
                sub = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
                kwargs[key] = nested[key](**sub)
            else:
                kwargs[key] = value
        return cls(**kwargs)


def paper() -> GenADConfig:
    """As the paper describes it: ResNet-50, 640×360 input (padded to 640×384), BEV 100×100, 100 map × 20 points,
    300 agents, hidden 256, per-instance latent 512, GRU hidden 512, 3 layers per attention block.

    No ego status in the BEV (the paper does not mention it; its numbers came from code that adds the CAN bus:
    ``apply_overrides(paper(), {"bev.use_ego_status": True})`` for a comparison). ``loss.plan_reg`` stays 1.0: the
    paper states no weight, and 1.0 weights the commanded-mode L1 mean as the paper's imitation term reads (3× the
    official code's effective weight, see ``LossConfig``)."""
    return GenADConfig(name="paper")


def official() -> GenADConfig:
    """The structural choices of the authors' code where they differ from the paper, without its indexing bugs:
    a scene-pooled VAE with latent 32, 1-layer interaction blocks, a 4-layer GRU of 128, ego state in the BEV, and
    ``plan_reg`` = 1/3 so that the plan L1 has upstream's effective weight (see ``LossConfig``)."""
    return GenADConfig(
        name="official",
        bev=BEVEncoderConfig(use_ego_status=True),
        interaction=InteractionConfig(ego_agent_layers=1, map_layers=1),
        trajectory=TrajectoryConfig(latent_dim=32, per_instance_latent=False, gru_hidden=128, gru_layers=4),
        loss=LossConfig(plan_reg=1.0 / 3.0),
    )


def tiny() -> GenADConfig:
    """Every component at small widths (about 1–2 M parameters) for CPU tests and toy training."""
    return GenADConfig(
        name="tiny",
        dim=64,
        geometry=GeometryConfig(bev_h=24, bev_w=24, image_hw=(96, 160)),
        backbone=BackboneConfig(depth="tiny", frozen_stages=0, frozen_batchnorm=False, out_stage=4),
        bev=BEVEncoderConfig(layers=2, heads=4, ffn_dim=128),
        detection=DetectionConfig(queries=50, layers=2, heads=4, ffn_dim=128),
        map=MapConfig(instances=20, points=10, layers=2, heads=4, ffn_dim=128),
        interaction=InteractionConfig(ego_agent_layers=1, map_layers=1, heads=4, ffn_dim=128),
        trajectory=TrajectoryConfig(latent_dim=32, gru_hidden=32, gru_layers=4, decoder_hidden=128),
    )


PRESETS = {"paper": paper, "official": official, "tiny": tiny}

_SECTIONS = {"geometry": GeometryConfig, "backbone": BackboneConfig, "bev": BEVEncoderConfig,
             "detection": DetectionConfig, "map": MapConfig, "interaction": InteractionConfig,
             "trajectory": TrajectoryConfig, "loss": LossConfig}


def apply_overrides(config: GenADConfig, overrides: Mapping[str, object]) -> GenADConfig:
    """A copy of ``config`` with fields set by dotted key, e.g. ``{"bev.use_ego_status": "true", "dim": 128}``.

    Keys are ``section.field`` (``geometry``, ``backbone``, ``bev``, ``detection``, ``map``, ``interaction``,
    ``trajectory``, ``loss``) or a top-level field (``name``, ``dim``, ``history_frames``). String values are
    converted to the field's type: bool from true/false/1/0 (also yes/no), int, float (also a fraction such as
    ``1/3``), tuple from comma-separated items, a literal choice, and None from ``none`` (or ``null``) where the
    field allows None; other values must already have the field's type (ints are accepted for floats, lists for
    tuples).
    All overrides are applied together, then the config's validation runs again. Raises ValueError for an unknown
    key (naming it and the valid keys of its section) or a value the field cannot take.
    """
    top_level = {f.name: f for f in dataclasses.fields(GenADConfig) if f.name not in _SECTIONS}
    sections: dict[str, dict[str, object]] = {}
    changes: dict[str, object] = {}
    for key, value in overrides.items():
        section, dot, name = key.strip().partition(".")
        if not dot:
            if section not in top_level:
                what = "a section, not a field" if section in _SECTIONS else "unknown"
                raise ValueError(f"model setting {key!r} is {what}; valid keys are {', '.join(sorted(top_level))} "
                                 f"and section.field with a section among {', '.join(_SECTIONS)}")
            changes[section] = _convert_value(key, value, get_type_hints(GenADConfig)[section])
            continue
        if section not in _SECTIONS:
            raise ValueError(f"unknown model setting {key!r}: no section {section!r}; sections are "
                             f"{', '.join(_SECTIONS)} (top-level keys: {', '.join(sorted(top_level))})")
        cls = _SECTIONS[section]
        hints = get_type_hints(cls)
        valid = [f.name for f in dataclasses.fields(cls)]
        if name not in valid:
            raise ValueError(f"unknown model setting {key!r}; the keys of section {section!r} are "
                             f"{', '.join(f'{section}.{n}' for n in valid)}")
        sections.setdefault(section, {})[name] = _convert_value(key, value, hints[name])
    for section, fields_ in sections.items():
        changes[section] = dataclasses.replace(getattr(config, section), **fields_)
    return dataclasses.replace(config, **changes)      # GenADConfig.__post_init__ validates the result


_TRUE, _FALSE = ("true", "1", "yes"), ("false", "0", "no")


def _convert_value(key: str, value: object, kind: object) -> object:
    """``value`` as an instance of the annotation ``kind`` (strings parsed); ValueError naming ``key`` otherwise."""
    origin, args = get_origin(kind), get_args(kind)
    text = value.strip() if isinstance(value, str) else None
    optional = origin in (Union, types.UnionType) and type(None) in args
    if optional:
        if value is None or (text is not None and text.lower() in ("none", "null")):
            return None
        rest = [a for a in args if a is not type(None)]
        kind = rest[0] if len(rest) == 1 else Union[tuple(rest)]
        origin, args = get_origin(kind), get_args(kind)
    try:
        if origin is Literal:
            for choice in args:
                if value == choice or (text is not None and text == str(choice)):
                    return choice
            raise ValueError
        if origin is tuple:
            items = [t.strip() for t in text.split(",") if t.strip()] if text is not None else list(value)
            if len(args) == 2 and args[1] is Ellipsis:
                item_kinds = [args[0]] * len(items)
            elif len(items) == len(args):
                item_kinds = list(args)
            else:
                raise ValueError
            return tuple(_convert_value(key, item, k) for item, k in zip(items, item_kinds))
        if kind is bool:
            if isinstance(value, bool):
                return value
            if text is not None and text.lower() in _TRUE + _FALSE:
                return text.lower() in _TRUE
            raise ValueError
        if kind is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            if text is not None:
                return int(text)
            raise ValueError
        if kind is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                return float(value)
            if text is not None:
                return float(Fraction(text)) if "/" in text else float(text)
            raise ValueError
        if kind is str:
            if isinstance(value, str):
                return value
            raise ValueError
    except (ValueError, TypeError, ZeroDivisionError):
        pass
    else:
        raise ValueError(f"model setting {key!r}: unsupported field type {kind!r}")
    none = " or none" if optional else ""
    raise ValueError(f"model setting {key!r}: cannot use {value!r}; expected {_describe(kind)}{none}")


def _describe(kind: object) -> str:
    origin, args = get_origin(kind), get_args(kind)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"comma-separated {_describe(args[0])}s"
        return f"{len(args)} comma-separated values ({', '.join(_describe(a) for a in args)})"
    if kind is bool:
        return "a bool (true/false/1/0)"
    return getattr(kind, "__name__", repr(kind))


def not_genad_settings(config: GenADConfig) -> tuple[str, ...]:
    """The settings of ``config`` that make it something other than GenAD (the optional detection aids), as
    ``section.field=value``; empty for every preset."""
    departures = []
    if config.loss.bev_heatmap > 0:
        departures.append(f"loss.bev_heatmap={config.loss.bev_heatmap:g}")
    if config.detection.query_init != "learned":
        departures.append(f"detection.query_init={config.detection.query_init}")
    return tuple(departures)


def preset(name: str) -> GenADConfig:
    """The preset called ``name`` (``paper``, ``official`` or ``tiny``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}") from None
