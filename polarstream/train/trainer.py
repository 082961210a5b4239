"""The training loop: data, model, optimiser, schedule, checkpoints, logs, evaluation, DDP."""
import dataclasses
import json
import math
import os
import time
from typing import Dict, Optional

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from tqdm import tqdm

from polarstream.data.augment import GlobalAugmentation
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.eval.evaluate import headline_metrics
from polarstream.models import ContextMode, ModelConfig, PolarStreamModel
from polarstream.models.losses import REGRESSION_PARTS
from polarstream.models.registry import network_config, preset_defaults
from polarstream.train.batches import EpochAugmentedSectors, TrainingCollate, batch_to_device
from polarstream.train.class_weights import inverse_sqrt_frequency_weights, segmentation_label_counts
from polarstream.train.csv_log import CsvLog
from polarstream.train.distributed import (ProcessInfo, barrier, mean_over_processes,
                                           setup_processes, teardown)
from polarstream.train.evaluation import SplitEvaluator
from polarstream.train.optim import build_optimizer, build_schedule, clip_gradients
from polarstream.train.options import TrainOptions
from polarstream.data.sampling import visible_box_classes
from polarstream.train.run_folder import (EVAL_DIR, EVAL_LOG, LAST_CHECKPOINT, SUMMARY, TRAIN_LOG,
                                          clear_previous_run, epoch_checkpoint, previous_run)
from polarstream.train.sampler import RunBatches, epoch_order, shard_size
from polarstream.train.state import load_training_state, save_training_state
from polarstream.train.sweep_loss import SweepLoss

LOSS_NAMES = ('total', 'heatmap', 'regression', 'segmentation')
REGRESSION_PART_NAMES = tuple(f'regression_{name}' for name, _ in REGRESSION_PARTS)
# New columns go last: a log begun by an earlier version keeps its header on resume (CsvLog).
STEP_COLUMNS = (('step', 'epoch', 'lr', 'momentum') + LOSS_NAMES
                + ('grad_norm', 'seconds', 'data_seconds') + REGRESSION_PART_NAMES)
EVAL_COLUMNS = ('epoch', 'step', 'mAP', 'NDS', 'mIoU', 'PQ', 'seconds')


def with_preset_defaults(options: TrainOptions) -> TrainOptions:
    """``options`` with ``context`` / ``nsweeps`` left at None set to the preset's defaults."""
    defaults = preset_defaults(options.preset)
    return dataclasses.replace(options, **{key: value for key, value in defaults.items()
                                           if getattr(options, key) is None})


def model_config(options: TrainOptions) -> ModelConfig:
    """The network of ``options.preset`` with the requested sectors and context."""
    options = with_preset_defaults(options)
    return network_config(options.preset, options.sectors, options.context)


def _check(options: TrainOptions, info: ProcessInfo) -> None:
    """Each message names the ``polarstream train`` option at fault."""
    for flag, value, least in (('--epochs', options.epochs, 1), ('--batch-size', options.batch_size, 1),
                               ('--workers', options.workers, 0), ('--max-steps', options.max_steps, 1)):
        if value is not None and value < least:
            raise ValueError(f'{flag} must be >= {least}, got {value}')
    if options.sync_bn and info.device.type != 'cuda':
        raise ValueError('--sync-bn: SyncBatchNorm needs CUDA devices')
    if options.resume and options.overwrite:
        raise ValueError('--resume and --overwrite exclude each other')


def _check_out(options: TrainOptions) -> None:
    """A new run (no ``resume``) starts in a folder without a previous run, or clears it
    (``overwrite``)."""
    found = [] if options.resume else previous_run(options.out)
    if found and not options.overwrite:
        raise FileExistsError(f'--out {options.out!r} holds a previous run '
                              f'({", ".join(os.path.basename(p) for p in found)}); pass --resume '
                              f'{os.path.join(options.out, LAST_CHECKPOINT)} to continue it or '
                              '--overwrite to replace it')


def _check_config(config: ModelConfig, options: TrainOptions) -> None:
    """A network given to :func:`train` must stream like ``options`` says."""
    if config.num_sectors != options.sectors or config.context != ContextMode(options.context):
        raise ValueError(f'the config streams {config.num_sectors} sectors with context '
                         f'{config.context.value!r}, the options {options.sectors} with '
                         f'{options.context!r}')


RESUME_MUST_MATCH = ('preset', 'sectors', 'context', 'batch_size', 'epochs', 'lr', 'weight_decay',
                     'seed', 'augment', 'class_balanced', 'nsweeps', 'dataroot', 'split')


def _check_resumable(state: Dict, options: TrainOptions, info: ProcessInfo) -> None:
    """A resumed run continues the same data order and schedule only with the same settings."""
    saved = state['options']
    changed = [key for key in RESUME_MUST_MATCH if saved.get(key) != getattr(options, key)]
    if state['progress'].get('world_size') != info.world_size:
        changed.append('number of processes')
    if changed:
        raise ValueError(f'cannot resume {options.resume}: {", ".join(changed)} differ from the '
                         'checkpoint\'s run')


class Trainer:
    """One process of a run; ``run()`` trains to the end (or ``max_steps``) and returns a summary."""

    def __init__(self, options: TrainOptions, info: ProcessInfo,
                 config: Optional[ModelConfig] = None):
        options = with_preset_defaults(options)
        _check(options, info)
        self.options, self.info = options, info
        self.resumed = load_training_state(options.resume) if options.resume else None
        if self.resumed:
            _check_resumable(self.resumed, options, info)
        if config is not None:
            _check_config(config, options)
        config = (ModelConfig.from_dict(self.resumed['config']) if self.resumed
                  else config or model_config(options))
        torch.manual_seed(options.seed)
        self.dataset = LidarKeyframeDataset(
            options.dataroot, options.version, options.split, nsweeps=options.nsweeps,
            with_previous=config.uses_previous_sweep, cache_dir=options.cache_dir)
        self.train_set = EpochAugmentedSectors(
            self.dataset, config.num_sectors, GlobalAugmentation() if options.augment else None,
            options.seed)
        self.class_weights = (self.resumed['class_weights'] if self.resumed else
                              inverse_sqrt_frequency_weights(segmentation_label_counts(self.dataset)))
        model = PolarStreamModel(config)
        if self.resumed:
            model.load_state_dict(self.resumed['model'])
        if options.sync_bn:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model.to(info.device).train()
        self.loss = SweepLoss(self.model, self.class_weights).to(info.device)
        self.forward = (DistributedDataParallel(self.loss, device_ids=[info.local_rank]
                                                if info.device.type == 'cuda' else None)
                        if info.distributed else self.loss)
        self.sample_classes = (visible_box_classes(self.dataset) if options.class_balanced
                               else None)
        self.steps_per_epoch = math.ceil(
            shard_size(len(self._epoch_order(0)), info.world_size) / options.batch_size)
        self.optimizer = build_optimizer(self.model, self.options)
        self.schedule = build_schedule(self.optimizer, self.options,
                                       options.epochs * self.steps_per_epoch)
        self.progress = {'epoch': 0, 'batch_in_epoch': 0, 'step': 0,
                         'world_size': info.world_size}
        if self.resumed:
            self.optimizer.load_state_dict(self.resumed['optimizer'])
            self.schedule.load_state_dict(self.resumed['schedule'])
            self.progress = dict(self.resumed['progress'])
        self.evaluator = None

    def _epoch_order(self, epoch: int) -> torch.Tensor:
        return epoch_order(len(self.dataset), self.options.seed, epoch, self.sample_classes,
                           self.model.config.detection.num_classes)

    def _loader(self, batches: RunBatches) -> DataLoader:
        """One DataLoader for all of ``batches``: its workers start once per run and load across
        the epochs' ends (with a loader per epoch, each epoch's first batch waited 5-11 s on a
        GPU machine with 12 workers: one worker building it alone)."""
        return DataLoader(self.train_set, batch_sampler=batches, num_workers=self.options.workers,
                          collate_fn=TrainingCollate(self.model.config),
                          pin_memory=self.info.device.type == 'cuda')

    def step(self, batch: Dict) -> Dict[str, float]:
        """One optimiser step on a collated batch; returns the losses (mean over processes)."""
        batch = batch_to_device(batch, self.info.device)
        self.optimizer.zero_grad(set_to_none=True)
        with torch.autocast(self.info.device.type, dtype=torch.bfloat16, enabled=self.options.amp):
            losses = self.forward(batch)
        if not torch.isfinite(losses['total']):
            raise FloatingPointError(f'non-finite loss at step {self.progress["step"]}: '
                                     f'{ {k: float(v) for k, v in losses.items()} }')
        losses['total'].backward()
        grad_norm = clip_gradients(self.model, self.options.grad_clip)
        self.optimizer.step()
        self.schedule.step()
        return mean_over_processes({**{k: losses[k] for k in LOSS_NAMES + REGRESSION_PART_NAMES},
                                    'grad_norm': grad_norm}, self.info)

    def save(self, name: str) -> str:
        path = os.path.join(self.options.out, name)
        if self.info.is_main:
            save_training_state(path, self.model, self.optimizer, self.schedule, self.progress,
                                self.class_weights, dataclasses.asdict(self.options))
        return path

    def split_evaluator(self) -> SplitEvaluator:
        """The validation split's evaluator, made on first use (main process only)."""
        if self.evaluator is None:
            self.evaluator = SplitEvaluator(self.options.dataroot, self.options.version,
                                            self.options.val_split, self.options.nsweeps,
                                            self.model.config.uses_previous_sweep,
                                            self.options.cache_dir, self.options.workers,
                                            split_option='--val-split')
        return self.evaluator

    def evaluate(self, epoch: int) -> Optional[Dict[str, float]]:
        """Devkit scores of the current weights on the validation split (main process only)."""
        metrics = None
        if self.info.is_main:
            started = time.perf_counter()
            summary = self.split_evaluator().evaluate(self.model, os.path.join(
                self.options.out, EVAL_DIR, f'epoch_{epoch + 1:03d}'), self.info.device)
            metrics = headline_metrics(summary)
            CsvLog(os.path.join(self.options.out, EVAL_LOG), EVAL_COLUMNS).write(
                {'epoch': epoch + 1, 'step': self.progress['step'], **metrics,
                 'seconds': time.perf_counter() - started})
            tqdm.write(f'epoch {epoch + 1} ' + '  '.join(f'{k} {v:.4f}' for k, v in metrics.items()))
        barrier(self.info)
        return metrics

    def _end_epoch(self, epoch: int, metrics: Optional[Dict[str, float]]):
        """After ``epoch``'s last step: its checkpoint, its evaluation when due, ``last.pt``;
        returns the metrics (``metrics`` when none are due)."""
        self.progress.update(epoch=epoch + 1, batch_in_epoch=0)
        self.save(epoch_checkpoint(epoch + 1))
        if self.options.eval_every and (epoch + 1) % self.options.eval_every == 0:
            metrics = self.evaluate(epoch)
        self.save(LAST_CHECKPOINT)
        barrier(self.info)
        return metrics

    def _batches(self) -> RunBatches:
        return RunBatches(self._epoch_order, self.info.rank, self.info.world_size,
                          self.options.batch_size, self.progress['epoch'],
                          self.progress['batch_in_epoch'], self.options.epochs)

    def run(self) -> Dict:
        options, info = self.options, self.info
        os.makedirs(options.out, exist_ok=True)
        log = CsvLog(os.path.join(options.out, TRAIN_LOG), STEP_COLUMNS) if info.is_main else None
        last_losses, metrics, last_epoch = None, None, None
        if info.is_main and options.eval_every and options.eval_every <= options.epochs:
            self.split_evaluator()  # a validation split the devkit cannot score fails now
        stop = options.max_steps is not None and self.progress['step'] >= options.max_steps
        if not stop and self.progress['epoch'] < options.epochs \
                and not self._batches().epoch_batches(self.progress['epoch']):
            # resumed after the last step of an epoch whose end was not reached (--max-steps)
            metrics = self._end_epoch(self.progress['epoch'], metrics)
        if stop or self.progress['epoch'] >= options.epochs:
            return self._summary(last_epoch, last_losses, metrics)
        batches, bar = self._batches(), None
        waited = time.perf_counter()
        for (epoch, last_of_epoch), batch in zip(batches.plan(), self._loader(batches)):
            if bar is None:
                bar = tqdm(total=self.steps_per_epoch, initial=self.progress['batch_in_epoch'],
                           desc=f'epoch {epoch + 1}/{options.epochs}', disable=not info.is_main,
                           dynamic_ncols=True)
            started = time.perf_counter()
            last_losses, last_epoch = self.step(batch), epoch + 1
            self.progress['step'] += 1
            self.progress['batch_in_epoch'] += 1
            group = self.optimizer.param_groups[0]
            if log is not None:
                log.write({'step': self.progress['step'], 'epoch': epoch + 1, 'lr': group['lr'],
                           'momentum': group['betas'][0], **last_losses,
                           'seconds': time.perf_counter() - started,
                           'data_seconds': started - waited})
            bar.set_postfix({k: f'{last_losses[k]:.3f}' for k in LOSS_NAMES}, refresh=False)
            bar.update()
            if options.max_steps is not None and self.progress['step'] >= options.max_steps:
                bar.close()
                self.save(LAST_CHECKPOINT)
                barrier(info)
                break
            if last_of_epoch:
                bar.close()
                bar = None
                metrics = self._end_epoch(epoch, metrics)
            waited = time.perf_counter()
        return self._summary(last_epoch, last_losses, metrics)

    def _summary(self, last_epoch, last_losses, metrics) -> Dict:
        return {'epoch': last_epoch, 'epochs_completed': self.progress['epoch'],
                'step': self.progress['step'], 'losses': last_losses, 'metrics': metrics,
                'checkpoint': os.path.join(self.options.out, LAST_CHECKPOINT)}


def train(options: TrainOptions, config: Optional[ModelConfig] = None) -> Dict:
    """Runs training in this process (one of ``torchrun``'s, or alone); returns the summary.

    ``config`` trains that network instead of ``options.preset``'s (ablations); its sector count
    and context must be ``options``'. A resumed run keeps the network of its checkpoint.
    """
    _check_out(options)
    info = setup_processes(options.device)
    try:
        if info.is_main and options.overwrite:
            clear_previous_run(options.out)
        barrier(info)
        summary = Trainer(options, info, config).run()
        if info.is_main:
            with open(os.path.join(options.out, SUMMARY), 'w') as f:
                json.dump(summary, f, indent=2)
        return summary
    finally:
        teardown(info)
