"""Training settings (optimiser, schedule, batch, augmentation, run control): a frozen dataclass and presets.

The model's settings live in ``genad_model.config``; a run stores both (``config.json`` and every checkpoint).
``official``/``paper`` reproduce the authors' config (training.md §1.3): AdamW lr 2e-4, weight decay 0.01 on
every parameter, the ResNet at 0.1× lr (not the FPN), gradient clipping at L2 norm 35, a linear warm-up over 500
iterations from lr/3 and a cosine per *epoch* down to 1e-3·lr, 60 epochs, global batch 8 (1 sample × 8 GPUs).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Mapping, Sequence


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``batch_size`` is the **global** batch (split evenly over processes); ``steps`` (if set)
    overrides ``epochs``; the epoch length is always ``ceil(train keyframes / batch_size)``."""

    lr: float = 2e-4
    backbone_lr_mult: float = 0.1        # the ResNet (``backbone.resnet.*``) only; the FPN keeps the full lr
    weight_decay: float = 0.01           # on every parameter (norms, biases and embeddings included)
    betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    grad_clip: float = 35.0              # L2 norm over all parameters; 0 disables
    warmup_iters: int = 500
    warmup_ratio: float = 1.0 / 3.0      # the warm-up starts at lr · warmup_ratio
    min_lr_ratio: float = 1e-3           # the cosine ends at lr · min_lr_ratio
    epochs: int = 60
    steps: int | None = None
    batch_size: int = 8
    seed: int = 0
    photometric: bool = True             # PhotoMetricDistortion on every camera of the current frame
    gridmask_p: float = 0.7              # GridMask probability (ratio 0.5, mode 1); 0 disables
    history_pool: int = 3                # history frames are a random choice among this many previous keyframes
    workers: int = 2                     # DataLoader worker processes per training process
    threads: int = 1                     # torch intra-op threads per process
    device: Literal["cpu", "cuda"] = "cpu"
    amp: Literal["off", "bf16"] = "off"
    ckpt_every: int = 1000
    val_every: int = 0                   # 0: no validation during training
    val_scenes: int | None = None        # validate on the first K val scenes only (None: all)
    log_every: int = 1

    def __post_init__(self) -> None:
        """Refuse settings no run can use, naming the field (``train.FIELD``, as ``--set`` spells it)."""
        check_at_least(self, "train.", {"epochs": 1, "batch_size": 1, "threads": 1, "ckpt_every": 1, "log_every": 1,
                                        "history_pool": 1, "workers": 0, "val_every": 0, "warmup_iters": 0, "seed": 0,
                                        "steps": 1, "val_scenes": 1}, optional=("steps", "val_scenes"))
        positive = {"lr": self.lr, "adam_eps": self.adam_eps}
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"train.{name} must be > 0, got {value!r}")
        for name in ("weight_decay", "grad_clip", "backbone_lr_mult"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"train.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("gridmask_p", "warmup_ratio", "min_lr_ratio"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"train.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"train.betas must be two numbers in [0, 1), got {self.betas!r}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"train.device must be 'cpu' or 'cuda', got {self.device!r}")
        if self.amp not in ("off", "bf16"):
            raise ValueError(f"train.amp must be 'off' or 'bf16', got {self.amp!r}")

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training settings {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def check_at_least(settings, prefix: str, bounds: Mapping[str, int], optional: Sequence[str] = ()) -> None:
    """ValueError naming ``prefix + field`` for the first field of ``settings`` that is not an integer ≥ its bound in
    ``bounds``; the fields in ``optional`` may also be None."""
    for name, low in bounds.items():
        value = getattr(settings, name)
        if value is None and name in optional:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            none = "None or " if name in optional else ""
            raise ValueError(f"{prefix}{name} must be {none}an integer >= {low}, got {value!r}")


def official_train() -> TrainConfig:
    """The authors' schedule (training.md §1.3)."""
    return TrainConfig()


def tiny_train() -> TrainConfig:
    """Scaled for the ``tiny`` model on a CPU: the tiny backbone is trained from scratch, so it gets the full lr;
    a higher lr and a short warm-up suit runs of a few hundred steps; batch 4."""
    return TrainConfig(lr=1e-3, backbone_lr_mult=1.0, warmup_iters=20, epochs=60, batch_size=4, ckpt_every=200)


TRAIN_PRESETS = {"paper": official_train, "official": official_train, "tiny": tiny_train}


def train_preset(name: str) -> TrainConfig:
    """The training settings that go with model preset ``name``."""
    try:
        return TRAIN_PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(TRAIN_PRESETS)}") from None


def apply_train_overrides(config: TrainConfig, overrides: dict[str, str]) -> TrainConfig:
    """``{"field": "text"}`` → a copy with those TrainConfig fields set (text converted to the field's type)."""
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    changes = {}
    for key, text in overrides.items():
        if key not in fields:
            raise ValueError(f"unknown setting train.{key}; train settings are: {', '.join(sorted(fields))}")
        current = getattr(config, key)
        changes[key] = _convert(text, current, f"train.{key}")
    return config.replace(**changes)


def _convert(text: str, current, key: str):
    if not isinstance(text, str):
        return text
    low = text.strip().lower()
    if low in ("none", "null"):
        return None
    try:
        if isinstance(current, bool):
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if isinstance(current, tuple):
            return tuple(type(current[0])(v) for v in text.split(",")) if current else tuple(text.split(","))
        if current is None:
            for kind in (int, float):
                try:
                    return kind(text)
                except ValueError:
                    pass
    except ValueError:
        raise ValueError(f"{key}={text!r}: expected a value like {current!r}") from None
    return text
