"""The files a training run writes into its ``--out`` folder: finding and clearing a previous
run's, so that a new run never mixes with it."""
import glob
import os
import shutil
from typing import List

LAST_CHECKPOINT, TRAIN_LOG, EVAL_LOG, SUMMARY, EVAL_DIR = (
    'last.pt', 'train_log.csv', 'eval_log.csv', 'summary.json', 'eval')
RUN_FILES = (LAST_CHECKPOINT, TRAIN_LOG, EVAL_LOG, SUMMARY, EVAL_DIR)
EPOCH_CHECKPOINTS = 'epoch_*.pt'  # epoch_001.pt, ...


def previous_run(out: str) -> List[str]:
    """The paths of a previous run's files in ``out``."""
    paths = [os.path.join(out, name) for name in RUN_FILES]
    return sorted([p for p in paths if os.path.exists(p)]
                  + glob.glob(os.path.join(out, EPOCH_CHECKPOINTS)))


def epoch_checkpoint(epoch: int) -> str:
    """The checkpoint name after ``epoch`` (1-based) epochs."""
    return f'epoch_{epoch:03d}.pt'


def clear_previous_run(out: str) -> None:
    for path in previous_run(out):
        if os.path.isdir(path):
            shutil.rmtree(path)
        else:
            os.remove(path)
