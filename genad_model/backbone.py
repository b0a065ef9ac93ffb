"""Image backbone: a ResNet in the torchvision module layout (so torchvision state dicts load) and a one-level
FPN neck (1×1 conv + 3×3 conv to the token width, no norm, no activation).

Depths 18/34 (basic blocks) and 50 (bottlenecks, stride on the 3×3 conv) follow torchvision exactly, without
``fc``. Depth ``"tiny"`` is the CPU network of the reference's section 17: stem 7×7 conv 3→16 stride 2 (no max
pool), then one basic block per stage, layer1 16→16 stride 1, layer2 16→32, layer3 32→64, layer4 64→128 each
stride 2 (total stride 16 at layer4). Nothing is ever downloaded; ``load_pretrained`` reads a local file.
"""
from __future__ import annotations

import os

import torch
from torch import nn

from genad_model.config import BackboneConfig

RESNET_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3), 50: (3, 4, 6, 3)}
RESNET_WIDTHS = (64, 128, 256, 512)
TINY_WIDTHS = (16, 32, 64, 128)
TINY_STEM_WIDTH = 16
BN_BUFFER_SUFFIX = "num_batches_tracked"


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm2d with fixed statistics and affine parameters, all stored as buffers (no gradient).

    State-dict keys are those of ``nn.BatchNorm2d`` (weight, bias, running_mean, running_var); a
    ``num_batches_tracked`` entry in a loaded state dict is accepted and dropped.
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(channels))
        self.register_buffer("bias", torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs) -> None:
        state_dict.pop(prefix + BN_BUFFER_SUFFIX, None)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.weight * (self.running_var + self.eps).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale[None, :, None, None] + shift[None, :, None, None]

    def extra_repr(self) -> str:
        return f"{self.weight.numel()}, eps={self.eps}"


def _norm(channels: int, frozen: bool) -> nn.Module:
    return FrozenBatchNorm2d(channels) if frozen else nn.BatchNorm2d(channels)


def _downsample(cin: int, cout: int, stride: int, frozen_bn: bool) -> nn.Sequential | None:
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), _norm(cout, frozen_bn))


class BasicBlock(nn.Module):
    """Two 3×3 convs (stride on the first) + identity / 1×1 projection shortcut; torchvision names."""

    expansion = 1

    def __init__(self, cin: int, width: int, stride: int, frozen_bn: bool) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, width, 3, stride=stride, padding=1, bias=False)
        self.bn1 = _norm(width, frozen_bn)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1, bias=False)
        self.bn2 = _norm(width, frozen_bn)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(cin, width, stride, frozen_bn)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class Bottleneck(nn.Module):
    """1×1 reduce, 3×3 (stride here, "pytorch" style), 1×1 expand ×4, + shortcut; torchvision names."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int, frozen_bn: bool) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = _norm(width, frozen_bn)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, bias=False)
        self.bn2 = _norm(width, frozen_bn)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = _norm(cout, frozen_bn)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(cin, cout, stride, frozen_bn)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


class ResNet(nn.Module):
    """conv1/bn1/relu[/maxpool] then layer1…layer{out_stage}; returns the last built stage's map.

    Stages after ``out_stage`` are not built (their keys in a loaded state dict are ignored).
    """

    def __init__(self, depth: str | int, out_stage: int = 4, frozen_bn: bool = False) -> None:
        super().__init__()
        if out_stage not in (1, 2, 3, 4):
            raise ValueError(f"out_stage must be 1, 2, 3 or 4, got {out_stage}")
        if depth == "tiny":
            block, blocks, widths, stem = BasicBlock, (1, 1, 1, 1), TINY_WIDTHS, TINY_STEM_WIDTH
            strides = (1, 2, 2, 2)
            self.maxpool = nn.Identity()
            stem_stride = 2
        elif depth in RESNET_BLOCKS:
            block = Bottleneck if depth == 50 else BasicBlock
            blocks, widths, stem, strides = RESNET_BLOCKS[depth], RESNET_WIDTHS, 64, (1, 2, 2, 2)
            self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
            stem_stride = 4
        else:
            raise ValueError(f"backbone depth must be 'tiny', 18, 34 or 50, got {depth!r}")
        self.depth, self.out_stage = depth, out_stage
        self.conv1 = nn.Conv2d(3, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = _norm(stem, frozen_bn)
        self.relu = nn.ReLU(inplace=True)
        cin = stem
        for stage in range(out_stage):
            layers = []
            for k in range(blocks[stage]):
                layers.append(block(cin, widths[stage], strides[stage] if k == 0 else 1, frozen_bn))
                cin = widths[stage] * block.expansion
            setattr(self, f"layer{stage + 1}", nn.Sequential(*layers))
        self.out_channels = cin
        self.stride = stem_stride * 2 ** (out_stage - 1)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    @property
    def stages(self) -> list[nn.Module]:
        return [getattr(self, f"layer{s + 1}") for s in range(self.out_stage)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        for stage in self.stages:
            x = stage(x)
        return x


class ImageBackbone(nn.Module):
    """ResNet (``self.resnet``, torchvision key names) + one-level FPN neck (``self.neck``) to ``dim`` channels.

    ``forward(images)``: (N, 3, H, W) normalised RGB → (N, dim, ⌈H/stride⌉, ⌈W/stride⌉).
    ``frozen_stages`` k ≥ 1 freezes the stem and layer1…layer k (no gradient, batch norms kept in eval mode
    through ``train()``); ``frozen_batchnorm`` makes every batch norm a :class:`FrozenBatchNorm2d`.
    """

    def __init__(self, config: BackboneConfig, dim: int) -> None:
        super().__init__()
        if not 0 <= config.frozen_stages <= config.out_stage:
            raise ValueError(f"frozen_stages must be in [0, out_stage={config.out_stage}], got {config.frozen_stages}")
        self.config = config
        self.resnet = ResNet(config.depth, config.out_stage, frozen_bn=config.frozen_batchnorm)
        self.neck = nn.Sequential(nn.Conv2d(self.resnet.out_channels, dim, 1),
                                  nn.Conv2d(dim, dim, 3, padding=1))
        for conv in self.neck:
            nn.init.xavier_uniform_(conv.weight)
            nn.init.zeros_(conv.bias)
        self.stride: int = self.resnet.stride
        self.out_channels: int = dim
        if config.pretrained_path is not None:
            self.load_pretrained(config.pretrained_path)
        for module in self.frozen_modules():
            for p in module.parameters():
                p.requires_grad_(False)

    def frozen_modules(self) -> list[nn.Module]:
        """The stem and the first ``frozen_stages`` stages (empty when ``frozen_stages`` is 0)."""
        k = self.config.frozen_stages
        if k == 0:
            return []
        return [self.resnet.conv1, self.resnet.bn1] + self.resnet.stages[:k]

    def train(self, mode: bool = True) -> ImageBackbone:
        super().train(mode)
        for module in self.frozen_modules():
            module.eval()
        return self

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (N, 3, H, W), got {tuple(images.shape)}")
        return self.neck(self.resnet(images))

    def load_pretrained(self, path: str | os.PathLike) -> None:
        """Load a local torchvision-format ResNet state dict into ``self.resnet``.

        ``fc.*`` and stages after ``out_stage`` are ignored, ``num_batches_tracked`` may be present or absent;
        any other missing or unexpected key, or a shape mismatch, raises ValueError naming the keys and file.
        """
        try:
            state = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
        except Exception as exc:   # not a torch file, truncated, pickled objects beyond tensors
            raise ValueError(f"{os.fspath(path)}: not a readable torch state dict ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:160]})") from None
        if not isinstance(state, dict):
            raise ValueError(f"{os.fspath(path)} does not hold a state dict (got {type(state).__name__})")
        if "state_dict" in state and isinstance(state["state_dict"], dict):
            state = state["state_dict"]
        skipped = ("fc.",) + tuple(f"layer{s}." for s in range(self.config.out_stage + 1, 5))
        state = {k: v for k, v in state.items() if not k.startswith(skipped)}
        own = self.resnet.state_dict()
        missing = sorted(k for k in own if k not in state and not k.endswith(BN_BUFFER_SUFFIX))
        unexpected = sorted(k for k in state if k not in own and not k.endswith(BN_BUFFER_SUFFIX))
        if missing or unexpected:
            raise ValueError(f"{os.fspath(path)} does not match the depth-{self.config.depth} ResNet: "
                             f"missing keys {missing}, unexpected keys {unexpected}")
        wrong = [f"{k} {tuple(v.shape)} (expected {tuple(own[k].shape)})" for k, v in state.items()
                 if k in own and v.shape != own[k].shape]
        if wrong:
            raise ValueError(f"{os.fspath(path)}: wrong tensor shapes: {wrong}")
        for key in own:
            if key.endswith(BN_BUFFER_SUFFIX) and key not in state:
                state[key] = own[key]
        state = {k: v for k, v in state.items() if k in own or k.endswith(BN_BUFFER_SUFFIX)}
        self.resnet.load_state_dict(state, strict=False)
