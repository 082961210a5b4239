"""Panoptic fusion: nearest same-class box above the score threshold; stuff gets instance 0."""

import numpy as np
import torch

from polarstream.data.classes import DETECTION_CLASSES
from polarstream.models.postprocess import Detections, PanopticFusionTable, panoptic_ids


def test_thing_points_take_the_nearest_same_class_box(rng):
    table = PanopticFusionTable.from_devkit()
    car_seg = int((table.seg_to_detection == DETECTION_CLASSES.index("car")).nonzero()[0])
    stuff = int((table.seg_to_detection == -1).nonzero()[-1])
    car = DETECTION_CLASSES.index("car")
    truck = DETECTION_CLASSES.index("truck")
    centres = torch.from_numpy(rng.uniform(-30, 30, (3, 2))).float()
    boxes = torch.zeros(3, 7)
    boxes[:, :2] = centres
    detections = Detections(boxes, torch.zeros(3, 2), torch.tensor([0.9, 0.8, 0.2]),
                            torch.tensor([car, car, car]))
    ids = torch.tensor([7, 8, 9])
    xy = torch.cat((centres[:2] + 0.1, centres[2:] + 0.1, torch.zeros(1, 2)))
    semantic = torch.tensor([car_seg, car_seg, car_seg, stuff])
    out = panoptic_ids(xy, semantic, detections, ids, table, 0.3)
    assert torch.equal(out // 1000, semantic)
    assert out[0] % 1000 == 7 and out[1] % 1000 == 8
    assert out[2] % 1000 in (7, 8)  # the 0.2-score box is not used
    assert out[3] % 1000 == 0
    trucks = Detections(boxes, torch.zeros(3, 2), torch.ones(3), torch.full((3,), truck))
    assert torch.equal(panoptic_ids(xy, semantic, trucks, ids, table, 0.3), semantic * 1000)


def test_fusion_table_maps_every_detection_class():
    table = PanopticFusionTable.from_devkit()
    assert sorted(table.seg_to_detection[table.seg_to_detection >= 0].tolist()) == list(range(10))


def _reference_ids(xy, semantic, boxes, box_ids, table, threshold):
    """Point by point: the first nearest usable box of the point's class (numpy, float64)."""
    point_class = table.seg_to_detection.numpy()[semantic.numpy()]
    centres, labels = boxes.boxes[:, :2].numpy(), boxes.labels.numpy()
    usable = boxes.scores.numpy() > threshold
    out = semantic.numpy() * 1000
    for i, (p, c) in enumerate(zip(xy.numpy(), point_class)):
        candidates = [k for k in range(len(labels)) if usable[k] and labels[k] == c]
        if c < 0 or not candidates or not np.isfinite(p).all():
            continue
        distances = [np.hypot(*(p - centres[k])) for k in candidates]
        out[i] += int(box_ids[candidates[int(np.argmin(distances))]])
    return out


def test_fusion_equals_a_point_by_point_reference(rng):
    """Random classes, scores and boxes on an integer grid (exact distances: ties go to the
    first box), some points NaN."""
    table = PanopticFusionTable.from_devkit()
    for _ in range(5):
        n, k = int(rng.integers(0, 400)), int(rng.integers(0, 40))
        xy = torch.from_numpy(rng.integers(-20, 21, (n, 2)).astype(np.float64))
        xy[torch.from_numpy(rng.random(n) < 0.05)] = float("nan")
        semantic = torch.from_numpy(rng.integers(0, 17, n))
        boxes = torch.zeros(k, 7, dtype=torch.float64)
        boxes[:, :2] = torch.from_numpy(rng.integers(-20, 21, (k, 2)).astype(np.float64))
        detections = Detections(boxes, torch.zeros(k, 2, dtype=torch.float64),
                                torch.from_numpy(rng.random(k)),
                                torch.from_numpy(rng.integers(0, len(DETECTION_CLASSES), k)))
        ids = torch.from_numpy(rng.permutation(999)[:k] + 1)
        got = panoptic_ids(xy, semantic, detections, ids, table, 0.3)
        want = _reference_ids(xy, semantic, detections, ids, table, 0.3)
        np.testing.assert_array_equal(got.numpy(), want)
