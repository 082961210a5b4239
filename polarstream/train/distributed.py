"""Process group setup for ``torchrun`` (NCCL on GPUs, gloo on CPU); a single process otherwise."""
import datetime
import os
from dataclasses import dataclass
from typing import Dict

import torch
import torch.distributed as dist

# The other processes wait at a barrier while the main process evaluates a whole split.
EVALUATION_TIMEOUT = datetime.timedelta(hours=4)


@dataclass(frozen=True)
class ProcessInfo:
    """This process's place in the run and the device it trains on."""

    rank: int
    local_rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup_processes(device: str) -> ProcessInfo:
    """Joins the ``torchrun`` process group when ``WORLD_SIZE`` > 1; picks the process's device
    (``cuda:LOCAL_RANK`` or ``cpu``)."""
    if device not in ('cuda', 'cpu'):
        raise ValueError(f"device must be 'cuda' or 'cpu', got {device!r}")
    if device == 'cuda' and not torch.cuda.is_available():
        raise ValueError('--device cuda but no CUDA device is available')
    world_size = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    local_rank = int(os.environ.get('LOCAL_RANK', '0'))
    if device == 'cuda':
        torch.cuda.set_device(local_rank)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group('nccl' if device == 'cuda' else 'gloo',
                                timeout=EVALUATION_TIMEOUT)
    target = torch.device('cuda', local_rank) if device == 'cuda' else torch.device('cpu')
    return ProcessInfo(rank, local_rank, world_size, target)


def barrier(info: ProcessInfo) -> None:
    if info.distributed:
        dist.barrier()


def mean_over_processes(values: Dict[str, torch.Tensor], info: ProcessInfo) -> Dict[str, float]:
    """The mean of each scalar over all processes, as Python floats."""
    names = sorted(values)
    stacked = torch.stack([values[name].detach().float() for name in names])
    if info.distributed:
        dist.all_reduce(stacked)
        stacked /= info.world_size
    return dict(zip(names, stacked.tolist()))


def teardown(info: ProcessInfo) -> None:
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()
