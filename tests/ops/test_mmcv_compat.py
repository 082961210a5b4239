"""The mmcv-style shims against independent corner formulas and against polarstream's ops."""

import numpy as np
import pytest
import torch

import box_reference as ref
from devices import DEVICES
from polarstream.ops import box_iou_bev, box_iou_rotated, nms_bev, nms_rotated


def mmcv_corners(boxes, clockwise):
    """[N, 4, 2] corners of mmcv (x_ctr, y_ctr, width, height, angle) boxes, as mmcv documents
    them: centre + M(angle) (+-w/2, +-h/2) with M the rotation matrix for CW, its transpose for
    CCW. Returned counter-clockwise in the x-right / y-up sense (CCW boxes mirror the order)."""
    b = np.asarray(boxes, dtype=np.float64)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    if not clockwise:
        s = -s
    u = np.array([1, -1, -1, 1])[None] * b[:, 2:3] / 2
    v = np.array([1, 1, -1, -1])[None] * b[:, 3:4] / 2
    x = b[:, 0:1] + c[:, None] * u - s[:, None] * v
    y = b[:, 1:2] + s[:, None] * u + c[:, None] * v
    return np.stack([x, y], axis=-1)


def mmcv_boxes(rng, n):
    b = ref.random_boxes(rng, n, spread=3)
    return torch.from_numpy(b).double()  # (cx, cy, w, h, angle) columns as generated


@pytest.mark.parametrize("clockwise", [True, False])
def test_box_iou_rotated_matches_corner_reference(rng, clockwise):
    a, b = mmcv_boxes(rng, 60), mmcv_boxes(rng, 50)
    ca, cb = mmcv_corners(a, clockwise), mmcv_corners(b, clockwise)
    i, j = np.meshgrid(np.arange(60), np.arange(50), indexing="ij")
    inter = ref.polygon_intersection_area(ca[i.ravel()], cb[j.ravel()]).reshape(60, 50)
    area_a, area_b = (a[:, 2] * a[:, 3]).numpy(), (b[:, 2] * b[:, 3]).numpy()
    iou = inter / (area_a[:, None] + area_b[None] - inter)
    np.testing.assert_allclose(box_iou_rotated(a, b, clockwise=clockwise).numpy(), iou, atol=1e-9)
    np.testing.assert_allclose(box_iou_rotated(a, b, "iof", clockwise=clockwise).numpy(),
                               inter / area_a[:, None], atol=1e-9)
    np.testing.assert_allclose(box_iou_rotated(a[:50], b, aligned=True, clockwise=clockwise).numpy(),
                               np.diag(iou[:50]), atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
def test_shims_equal_our_ops_after_conversion(rng, device):
    dets = mmcv_boxes(rng, 200).float().to(device)
    ours = dets.clone()  # (x, y, l, w, yaw) = (cx, cy, width, height, angle) for clockwise
    ccw = dets.clone()
    ccw[:, 4] = -ccw[:, 4]  # the CCW convention's boxes are ours with the angle negated
    torch.testing.assert_close(box_iou_rotated(dets, dets), box_iou_bev(ours, ours), rtol=0, atol=0)
    torch.testing.assert_close(box_iou_rotated(ccw, ccw[:50], clockwise=False),
                               box_iou_bev(ours, ours[:50]), rtol=0, atol=0)
    scores = torch.rand(200, device=device)
    labels = torch.randint(0, 3, (200,), device=device)
    for lab in (None, labels):
        kept, keep = nms_rotated(dets, scores, 0.2, lab)
        assert keep.tolist() == nms_bev(ours, scores, 0.2, lab).tolist()
        assert kept.shape == (len(keep), 6)
        torch.testing.assert_close(kept, torch.cat((dets[keep], scores[keep, None]), 1))
        assert torch.all(kept[1:, 5] <= kept[:-1, 5])
        _, keep_ccw = nms_rotated(ccw, scores, 0.2, lab, clockwise=False)
        assert keep_ccw.tolist() == keep.tolist()


def test_empty_and_bad_shapes():
    kept, keep = nms_rotated(torch.zeros(0, 5), torch.zeros(0), 0.1)
    assert kept.shape == (0, 6) and keep.shape == (0,) and keep.dtype == torch.long
    with pytest.raises(ValueError, match=r"dets must be \[N, 5\]"):
        nms_rotated(torch.zeros(3, 7), torch.zeros(3), 0.1)
    with pytest.raises(ValueError, match=r"bboxes2 must be \[N, 5\]"):
        box_iou_rotated(torch.zeros(3, 5), torch.zeros(3, 6))
