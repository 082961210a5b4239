"""Score results with the devkit's evaluators: DetectionEval (detection_cvpr_2019), LidarSegEval and
the panoptic segmentation evaluator."""
import contextlib
import io
import json
import os
from typing import Dict, Iterable

from nuscenes import NuScenes
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.detection.constants import TP_METRICS
from nuscenes.eval.detection.evaluate import DetectionEval
from nuscenes.eval.lidarseg.evaluate import LidarSegEval
from nuscenes.eval.panoptic.evaluate import NuScenesPanopticEval
from nuscenes.utils.splits import create_splits_scenes

from polarstream.eval.tasks import TASKS

DETECTION_RESULTS_NAME = 'detection_results.json'
PANOPTIC_MIN_POINTS = 15  # the devkit's default minimum instance size
# The devkit's evaluators that walk every scene the split names (DetectionEval takes the
# samples present instead).
WHOLE_SPLIT_TASKS = ('lidarseg', 'panoptic')


def check_split_scenes(nusc: NuScenes, split: str, tasks: Iterable[str] = TASKS,
                       name: str = 'split') -> None:
    """Raises ``ValueError`` (naming the option ``name``) when ``tasks`` include an evaluator
    that needs every scene of the devkit split ``split`` (lidarseg, panoptic) and the dataroot
    lacks some of them."""
    needing = [task for task in tasks if task in WHOLE_SPLIT_TASKS]
    splits = create_splits_scenes(verbose=False)
    if not needing or split not in splits:
        return
    present = {scene['name'] for scene in nusc.scene}
    missing = [scene for scene in splits[split] if scene not in present]
    if missing:
        raise ValueError(
            f'{name} {split!r}: the devkit\'s {" and ".join(needing)} evaluators need every '
            f'scene of the split, and {len(missing)} of its {len(splits[split])} scenes '
            f'({", ".join(missing[:3])}{", ..." if len(missing) > 3 else ""}) are not in '
            f'{nusc.dataroot}; choose a split the dataroot holds whole, or score detection alone')


def task_results_paths(results_dir: str, split: str) -> Dict[str, str]:
    """Where each task's predictions lie in a results folder (the devkit's layout)."""
    return {'detection': os.path.join(results_dir, DETECTION_RESULTS_NAME),
            'lidarseg': os.path.join(results_dir, 'lidarseg', split),
            'panoptic': os.path.join(results_dir, 'panoptic', split)}


def check_results(results_dir: str, split: str, tasks: Iterable[str] = TASKS,
                  name: str = 'results folder') -> None:
    """Raises ``FileNotFoundError`` (naming the option ``name``) when the predictions of a task
    in ``tasks`` are missing from ``results_dir``."""
    paths = task_results_paths(results_dir, split)
    missing = [task for task in tasks if not os.path.exists(paths[task])]
    if missing:
        raise FileNotFoundError(
            f'{name} {results_dir!r} has no {" and no ".join(missing)} predictions ('
            + ', '.join(os.path.relpath(paths[task], results_dir) for task in missing)
            + '); write them first (polarstream stream) or choose the tasks with --tasks')


def evaluate_detection(nusc: NuScenes, result_path: str, split: str, out_dir: str) -> Dict:
    """mAP, NDS, per-class AP (mean over distance thresholds) and TP errors, per class and mean."""
    evaluator = DetectionEval(nusc, config_factory('detection_cvpr_2019'), result_path, split, out_dir,
                              verbose=False)
    metrics, _ = evaluator.evaluate()
    return {'mAP': metrics.mean_ap, 'NDS': metrics.nd_score, 'class_AP': dict(metrics.mean_dist_aps),
            'tp_errors': metrics.tp_errors,
            'class_tp_errors': {name: {m: metrics.get_label_tp(name, m) for m in TP_METRICS}
                                for name in metrics.cfg.class_names}}


def evaluate_lidarseg(nusc: NuScenes, results_dir: str, split: str) -> Dict:
    """mIoU (16 classes, ignore excluded) and per-class IoU."""
    result = LidarSegEval(nusc, results_dir, split, verbose=False).evaluate()
    class_iou = {name: float(iou) for name, iou in result['iou_per_class'].items() if name != 'ignore'}
    return {'mIoU': result['miou'], 'class_IoU': class_iou}


def evaluate_panoptic(nusc: NuScenes, results_dir: str, split: str, out_dir: str) -> Dict:
    """PQ, SQ, RQ (mean over the 16 classes) and per-class PQ/SQ/RQ."""
    evaluator = NuScenesPanopticEval(nusc, results_dir, split, 'segmentation', PANOPTIC_MIN_POINTS, out_dir,
                                     verbose=False)
    result = evaluator.evaluate_segmentation()
    overall = result['all']
    return {'PQ': overall['PQ'], 'SQ': overall['SQ'], 'RQ': overall['RQ'],
            'class_PQ': {name: v['PQ'] for name, v in result.items() if name not in ('all', 'ignore')},
            'class_SQ': {name: v['SQ'] for name, v in result.items() if name not in ('all', 'ignore')},
            'class_RQ': {name: v['RQ'] for name, v in result.items() if name not in ('all', 'ignore')}}


def evaluate_all(nusc: NuScenes, results_dir: str, split: str, tasks: Iterable[str] = TASKS,
                 out_dir: str = None, quiet: bool = True) -> Dict:
    """Run the requested devkit evaluators on a results folder.

    ``results_dir`` holds ``detection_results.json`` and the ``lidarseg/<split>`` and
    ``panoptic/<split>`` folders. Returns {'detection': ..., 'lidarseg': ..., 'panoptic': ...}
    for the requested tasks; also written to ``<out_dir>/metrics.json`` (out_dir defaults to
    ``<results_dir>/eval``). ``quiet`` silences the devkit's progress prints.
    """
    tasks = list(tasks)
    unknown = set(tasks) - set(TASKS)
    if unknown:
        raise ValueError(f'unknown tasks {sorted(unknown)}; choose from {TASKS}')
    check_split_scenes(nusc, split, tasks)
    check_results(results_dir, split, tasks)
    out_dir = out_dir or os.path.join(results_dir, 'eval')
    os.makedirs(out_dir, exist_ok=True)
    summary = {}
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext(), \
            contextlib.redirect_stderr(sink) if quiet else contextlib.nullcontext():
        if 'detection' in tasks:
            summary['detection'] = evaluate_detection(nusc, task_results_paths(results_dir, split)['detection'],
                                                      split, os.path.join(out_dir, 'detection'))
        if 'lidarseg' in tasks:
            summary['lidarseg'] = evaluate_lidarseg(nusc, results_dir, split)
        if 'panoptic' in tasks:
            summary['panoptic'] = evaluate_panoptic(nusc, results_dir, split, os.path.join(out_dir, 'panoptic'))
    with open(os.path.join(out_dir, 'metrics.json'), 'w') as f:
        json.dump(summary, f, indent=2, default=float)
    return summary


def headline_metrics(summary: Dict) -> Dict[str, float]:
    """mAP, NDS, mIoU and PQ of an ``evaluate_all`` summary."""
    return {'mAP': summary['detection']['mAP'], 'NDS': summary['detection']['NDS'],
            'mIoU': summary['lidarseg']['mIoU'], 'PQ': summary['panoptic']['PQ']}


def format_summary(summary: Dict) -> str:
    """Human-readable table of an ``evaluate_all`` summary."""
    lines = []
    if 'detection' in summary:
        det = summary['detection']
        lines.append(f"detection  mAP {det['mAP']:.4f}  NDS {det['NDS']:.4f}")
        lines.append('  TP errors: ' + '  '.join(f'{k} {v:.4f}' for k, v in det['tp_errors'].items()))
        for name, ap in det['class_AP'].items():
            errors = '  '.join(f'{k} {v:.3f}' for k, v in det['class_tp_errors'][name].items())
            lines.append(f'  {name:22s} AP {ap:.4f}  {errors}')
    if 'lidarseg' in summary:
        seg = summary['lidarseg']
        lines.append(f"lidarseg   mIoU {seg['mIoU']:.4f}")
        lines += [f'  {name:22s} IoU {iou:.4f}' for name, iou in seg['class_IoU'].items()]
    if 'panoptic' in summary:
        pan = summary['panoptic']
        lines.append(f"panoptic   PQ {pan['PQ']:.4f}  SQ {pan['SQ']:.4f}  RQ {pan['RQ']:.4f}")
        lines += [f"  {name:22s} PQ {pan['class_PQ'][name]:.4f}  SQ {pan['class_SQ'][name]:.4f}  "
                  f"RQ {pan['class_RQ'][name]:.4f}" for name in pan['class_PQ']]
    return '\n'.join(lines)
