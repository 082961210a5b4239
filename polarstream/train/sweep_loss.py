"""The training forward pass of one batch of sweeps: every sector in order, one loss per sweep."""
from typing import Dict, Optional, Sequence

import torch
from torch import nn

from polarstream.models import ContextMode, MemoryMode, PolarStreamModel
from polarstream.models.registry import memory_state
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.losses import total_loss
from polarstream.streaming.context import StreamContext
from polarstream.train.batches import model_points
from polarstream.train.sweep_padding import SweepPadding


class SweepLoss(nn.Module):
    """``forward(batch)`` -> loss dict (``total_loss``) of a batch from ``TrainingCollate``.

    The sectors run in order with :class:`SweepPadding` and, for a streaming baseline, one
    memory state for the sweep (the LSTM state of Han et al. or STROBE's sweep memory), kept in
    the autograd graph so the loss of sector i also trains the sectors before it. When the
    network reads the previous sweep (bidirectional context, STROBE) the previous sweep
    (``prev_sectors``) first streams with the model in eval mode and no gradients, as the
    streaming runtime would have run it; a batch without previous clouds starts a stream (zero
    leading edges, empty memory). Heat maps, regression targets and point logits of all sectors
    are concatenated, so the loss is that of whole sweeps.
    """

    def __init__(self, model: PolarStreamModel, class_weights: Optional[torch.Tensor] = None):
        super().__init__()
        self.model = model
        self.register_buffer('class_weights', class_weights, persistent=False)
        # made once and moved with the module: a tensor made per step would be copied to the
        # device each step, a copy that waits for the device
        self.register_buffer('code_weights', torch.tensor(model.config.loss.code_weights),
                             persistent=False)
        config = model.config
        self.layer_grids = ([config.grid.downsampled(s) for s in model.backbone.conv_strides]
                            if config.grid.polar else [])

    def _previous_sweep(self, sectors: Sequence[Dict], batch_size: int):
        """Streams the previous sweep without gradients in eval mode; returns its conv inputs
        (bidirectional context, else None) and the memory state it leaves (or None)."""
        config = self.model.config
        bidirectional = config.context == ContextMode.BIDIRECTIONAL
        context = StreamContext(ContextMode.BIDIRECTIONAL if bidirectional else ContextMode.NONE,
                                config.grid, config.num_sectors,
                                self.model.backbone.conv_strides if bidirectional else ())
        memory = memory_state(config) if config.memory == MemoryMode.SWEEP_MEMORY else None
        was_training = self.model.training
        self.model.eval()
        with torch.no_grad():
            for index, sector in enumerate(sectors):
                pillars = self.model.pillarize(model_points(sector['features']), batch_size,
                                               sector['batch_index'])
                context.begin_sector(index, None)
                if memory is not None:
                    memory.begin_sector(index, None)
                self.model.backbone(pillars.canvas, context, memory)
                context.commit()
        context.end_sweep()
        if memory is not None:
            memory.end_sweep()
        self.model.train(was_training)
        return (context.previous if bidirectional else None), memory

    def forward(self, batch: Dict) -> Dict[str, torch.Tensor]:
        config = self.model.config
        batch_size = len(batch['meta'])
        previous, ego, memory = None, None, None
        if config.uses_previous_sweep and 'prev_sectors' in batch:
            previous, memory = self._previous_sweep(batch['prev_sectors'], batch_size)
            device = next(self.model.parameters()).device
            ego = batch['prev_ego'].to(device)
        if memory is None:
            memory = memory_state(config)
        padding = SweepPadding(config.context, self.layer_grids, previous,
                               None if previous is None else ego)
        maps, logits, labels = [], [], []
        for index, sector in enumerate(batch['sectors']):
            points = model_points(sector['features'])
            pillars = self.model.pillarize(points, batch_size, sector['batch_index'])
            padding.begin_sector(index)
            if memory is not None:
                memory.begin_sector(index, ego)
            features = self.model.backbone(pillars.canvas, padding, memory)
            detection, segmentation = self.model.heads(features, pillars.canvas)
            rows = sector['seg_rows']  # only the labelled points are scored
            cells = point_cells(points, pillars.index, config.sector_grid, rows)
            batch_index = sector['batch_index'].index_select(0, rows)
            logits.append(point_logits(segmentation, cells, batch_index))
            labels.append(sector['seg_labels'].index_select(0, rows))
            maps.append(detection)
        stacked = DetectionMaps(*(torch.cat(field) for field in zip(*maps)))
        return total_loss(stacked, batch['targets'], torch.cat(logits), torch.cat(labels),
                          config.loss, self.class_weights, self.code_weights)
