"""The options of a training run and of its optimiser (torch-free: the command line's defaults)."""
from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class OptimConfig:
    """lr: peak learning rate; div_factor: initial lr = lr / div_factor; momentum: AdamW beta1
    cycles from ``max_momentum`` down to ``base_momentum`` and back; pct_start: warm-up share."""

    lr: float = 0.01
    weight_decay: float = 0.01
    div_factor: float = 10.0
    pct_start: float = 0.4
    base_momentum: float = 0.85
    max_momentum: float = 0.95
    grad_clip: float = 35.0



@dataclass(frozen=True, kw_only=True)
class TrainOptions(OptimConfig):
    """Everything a run needs (the CLI fills it): the optimiser's fields (:class:`OptimConfig`)
    and these. ``preset`` names a network of :data:`~polarstream.models.registry.NETWORKS`;
    ``batch_size`` is per process; ``max_steps`` stops early (smoke tests) without changing the
    schedule; ``eval_every`` 0 never evaluates. ``context`` and ``nsweeps`` None take the
    preset's defaults (:func:`~polarstream.models.registry.preset_defaults`)."""

    dataroot: str
    out: str
    version: str = 'v1.0-mini'
    split: str = 'mini_train'
    val_split: str = 'mini_val'
    preset: str = 'paper'
    sectors: int = 1
    context: Optional[str] = None
    epochs: int = 20
    batch_size: int = 4
    workers: int = 2
    device: str = 'cpu'
    resume: Optional[str] = None
    overwrite: bool = False
    eval_every: int = 1
    seed: int = 0
    max_steps: Optional[int] = None
    amp: bool = False
    sync_bn: bool = False
    nsweeps: Optional[int] = None
    augment: bool = True
    class_balanced: bool = False
    cache_dir: Optional[str] = None
