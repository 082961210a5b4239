"""The whole chain scored by the devkit: ground truth written as predictions scores 1.0 on every
metric; degraded predictions score less; writers refuse bad input; frame conversions are exact."""
import json
import os

import numpy as np
import pytest
from pyquaternion import Quaternion

from polarstream.cli import main as cli_main
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.data.frames import global_boxes_to_lidar, lidar_boxes_to_global
from polarstream.eval.detection_results import lidar_detections_to_results, write_detection_results
from polarstream.eval.evaluate import DETECTION_RESULTS_NAME, evaluate_all
from polarstream.eval.ground_truth_predictions import write_ground_truth_predictions
from polarstream.eval.segmentation_results import write_lidarseg, write_panoptic


@pytest.fixture
def rng():
    seed = int.from_bytes(os.urandom(4), 'little')
    print(f'seed {seed}')
    return np.random.default_rng(seed)


@pytest.fixture(scope='module')
def val_dataset(tiny_dataroot, tiny_nusc, cache_dir):
    return LidarKeyframeDataset(tiny_dataroot, split='mini_val', nsweeps=1, with_previous=False,
                                cache_dir=cache_dir, nusc=tiny_nusc)


@pytest.fixture(scope='module')
def perfect(val_dataset, tiny_nusc, tmp_path_factory):
    results = str(tmp_path_factory.mktemp('perfect'))
    write_ground_truth_predictions(val_dataset, results)
    return results, evaluate_all(tiny_nusc, results, 'mini_val')


def _all_values(summary):
    det, seg, pan = summary['detection'], summary['lidarseg'], summary['panoptic']
    values = {'mAP': det['mAP'], 'NDS': det['NDS'], 'mIoU': seg['mIoU'], 'PQ': pan['PQ'], 'SQ': pan['SQ'],
              'RQ': pan['RQ']}
    values.update({f'AP {k}': v for k, v in det['class_AP'].items()})
    values.update({f'IoU {k}': v for k, v in seg['class_IoU'].items()})
    values.update({f'PQ {k}': v for k, v in pan['class_PQ'].items()})
    return values


def test_ground_truth_predictions_score_one(perfect):
    _, summary = perfect
    values = _all_values(summary)
    assert len(values) == 6 + 10 + 16 + 16
    for name, value in values.items():
        assert value == pytest.approx(1.0, abs=1e-6), name   # boxes are stored as float32
    for metric, error in summary['detection']['tp_errors'].items():
        assert error == pytest.approx(0.0, abs=1e-6), metric


def test_degraded_predictions_score_less(perfect, val_dataset, tiny_nusc, tmp_path, rng):
    source, _ = perfect
    results = str(tmp_path)
    with open(os.path.join(source, DETECTION_RESULTS_NAME)) as f:
        detections = json.load(f)
    for records in detections['results'].values():
        for r in records:
            r['translation'][0] += float(rng.choice([-1.2, 1.2]))
            r['velocity'] = [v + 1.0 for v in r['velocity']]
    with open(os.path.join(results, DETECTION_RESULTS_NAME), 'w') as f:
        json.dump(detections, f)
    for i, entry in enumerate(val_dataset.samples):
        labels = val_dataset.keyframe_labels(i)
        seg = np.where(labels['seg_labels'] > 0, labels['seg_labels'], 1)
        wrong = rng.random(len(seg)) < 0.1
        seg[wrong] = rng.integers(1, 17, wrong.sum())
        write_lidarseg(results, 'mini_val', entry['lidar_token'], seg)
        panoptic = np.where(labels['panoptic_labels'] >= 1000, labels['panoptic_labels'], 1000)
        write_panoptic(results, 'mini_val', entry['lidar_token'], np.where(wrong, seg * 1000, panoptic))
    summary = evaluate_all(tiny_nusc, results, 'mini_val')
    det = summary['detection']
    assert det['mAP'] < 0.9 and det['NDS'] < 0.9
    assert det['tp_errors']['trans_err'] > 0.5 and det['tp_errors']['vel_err'] > 0.5
    assert summary['lidarseg']['mIoU'] < 0.95 and summary['panoptic']['PQ'] < 0.95


def test_cli_eval_prints_the_metrics(perfect, tiny_dataroot, capsys, tmp_path):
    source, _ = perfect
    out = tmp_path / 'metrics.json'
    assert cli_main(['eval', '--dataroot', tiny_dataroot, '--results', source, '--tasks', 'lidarseg',
                     '--json', str(out)]) == 0
    assert 'mIoU 1.0000' in capsys.readouterr().out
    assert json.loads(out.read_text())['lidarseg']['mIoU'] == pytest.approx(1.0)


def test_results_json_lists_every_sample(val_dataset, tmp_path):
    tokens = [e['sample_token'] for e in val_dataset.samples]
    path = write_detection_results(str(tmp_path / 'r.json'), {}, tokens)
    with open(path) as f:
        data = json.load(f)
    assert set(data['results']) == set(tokens) and data['meta']['use_lidar'] is True
    with pytest.raises(ValueError, match='outside'):
        write_detection_results(str(tmp_path / 'r.json'), {'unknown': []}, tokens)


def test_writers_refuse_bad_predictions(tmp_path):
    with pytest.raises(ValueError, match='1..16'):
        write_lidarseg(str(tmp_path), 'mini_val', 'tok', np.array([0, 3]))
    with pytest.raises(ValueError, match='class in'):
        write_panoptic(str(tmp_path), 'mini_val', 'tok', np.array([17000]))
    with pytest.raises(ValueError, match='positive sizes'):
        lidar_detections_to_results('tok', np.eye(4), np.zeros((1, 7)), np.zeros((1, 2)), [0], [0.5])
    with pytest.raises(ValueError, match='labels'):
        lidar_detections_to_results('tok', np.eye(4), np.ones((1, 7)), np.zeros((1, 2)), [10], [0.5])


def test_frame_conversion_round_trips_exactly(rng):
    k = 50
    pose = np.eye(4)
    tilt = Quaternion(axis=rng.normal(size=3), angle=0.02) * Quaternion(axis=[0, 0, 1], angle=rng.uniform(-3, 3))
    pose[:3, :3], pose[:3, 3] = tilt.rotation_matrix, rng.normal(0, 100, 3)
    translation = rng.normal(0, 30, (k, 3))
    wlh = rng.uniform(0.3, 10, (k, 3))
    yaw = rng.uniform(-np.pi, np.pi, k)
    rotation = [list(Quaternion(axis=[0, 0, 1], angle=a).elements) for a in yaw]
    velocity = rng.normal(0, 5, (k, 2))
    boxes, lidar_velocity = global_boxes_to_lidar(translation, wlh, rotation, velocity, pose)
    t2, wlh2, yaw2, v2 = lidar_boxes_to_global(boxes, lidar_velocity, pose)
    np.testing.assert_allclose(t2, translation, atol=1e-9)
    np.testing.assert_allclose(wlh2, wlh, atol=1e-12)
    np.testing.assert_allclose(np.cos(yaw2 - yaw), 1.0, atol=1e-12)
    np.testing.assert_allclose(v2, velocity, atol=1e-9)
