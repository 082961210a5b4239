"""Training checkpoints: the model checkpoint format plus optimiser, schedule and progress.

``{'config', 'model'}`` as in :mod:`polarstream.models.checkpoint` (so ``load_model`` and
``polarstream stream --checkpoint`` read it), plus ``optimizer``, ``schedule`` (state dicts),
``progress`` (epoch, batch_in_epoch, step), ``class_weights`` and ``options`` (plain data).
"""
import os
from typing import Dict, Optional

import torch

from polarstream.models.checkpoint import save_checkpoint
from polarstream.models.polarstream_model import PolarStreamModel
from polarstream.models.shipped_weights import read_model_file

TRAINING_KEYS = ('config', 'model', 'optimizer', 'schedule', 'progress', 'class_weights', 'options')


def save_training_state(path: str, model: PolarStreamModel, optimizer: torch.optim.Optimizer,
                        schedule, progress: Dict[str, int], class_weights: Optional[torch.Tensor],
                        options: Dict) -> None:
    """Writes the checkpoint atomically (a partial file never replaces a good one)."""
    temporary = path + '.tmp'
    save_checkpoint(temporary, model, optimizer=optimizer.state_dict(),
                    schedule=schedule.state_dict(), progress=dict(progress),
                    class_weights=None if class_weights is None else class_weights.cpu(),
                    options=options)
    os.replace(temporary, path)


def load_training_state(path: str) -> Dict:
    """A training checkpoint's contents; clear errors for a missing file or a model-only one."""
    state = read_model_file(path)
    missing = [key for key in TRAINING_KEYS if key not in state]
    if missing:
        raise ValueError(f'{path}: not a training checkpoint (missing {missing}); a model-only '
                         'checkpoint cannot be resumed')
    return state
