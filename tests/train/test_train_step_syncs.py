"""A training step on a GPU reads back from the device only what docs/training.md lists: the
pillar index's two reads per call (the batch range and the output sizes), the loss's
finiteness check and the logged losses."""

import warnings

import torch

from devices import requires_cuda
from polarstream.train.batches import TrainingCollate
from polarstream.train.distributed import ProcessInfo
from polarstream.train.trainer import Trainer, TrainOptions

NUM_SECTORS = 2


def _pinned(value):
    if isinstance(value, torch.Tensor):
        return value.pin_memory()
    if isinstance(value, list):
        return [_pinned(v) for v in value]
    if isinstance(value, dict):
        return {k: _pinned(v) for k, v in value.items()}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(_pinned(v) for v in value))
    return value


@requires_cuda
def test_a_training_step_reads_back_only_the_listed_values(tiny_dataroot, cache_dir, tmp_path):
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small",
                           sectors=NUM_SECTORS, context="bidirectional", batch_size=1,
                           workers=0, device="cuda", eval_every=0, nsweeps=1,
                           cache_dir=cache_dir, amp=True)
    trainer = Trainer(options, ProcessInfo(0, 0, 1, torch.device("cuda")))
    collate = TrainingCollate(trainer.model.config)
    batches = [_pinned(collate([trainer.train_set[(0, i)]])) for i in (1, 2)]
    assert all("prev_sectors" in b for b in batches)
    trainer.step(batches[0])  # warm-up: allocations, cuDNN's choices
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            trainer.step(batches[1])
        finally:
            torch.cuda.set_sync_debug_mode("default")
    syncs = [str(w.message) for w in caught if "synchroniz" in str(w.message)]
    # two sweeps of NUM_SECTORS sectors, one pillar index each; isfinite; the logged losses
    assert len(syncs) <= 2 * (2 * NUM_SECTORS) + 2, syncs
