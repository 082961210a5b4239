"""Bird's-eye-view picture of one key frame: points coloured by lidarseg class, boxes drawn."""
import os

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.detection.utils import category_to_detection_name  # noqa: E402
from nuscenes.utils.data_classes import LidarPointCloud  # noqa: E402
from nuscenes.utils.data_io import load_bin_file  # noqa: E402

from polarstream.data.classes import category_mapper, raw_to_seg_lookup, seg_class_colors, seg_class_names  # noqa


def render_bev(nusc: NuScenes, sample_index: int, path: str, extent: float = 50.0) -> str:
    """Write a BEV PNG of key frame ``sample_index`` (in nusc.sample order) to ``path``.

    Points are in the LIDAR_TOP frame, coloured by their 16-class label; annotation boxes of the
    10 detection classes with at least one lidar point are drawn as footprints with a heading tick.
    """
    if not 0 <= sample_index < len(nusc.sample):
        raise ValueError(f'sample index {sample_index} out of range 0..{len(nusc.sample) - 1}')
    mapper = category_mapper(nusc)
    colors = seg_class_colors(mapper) / 255.0
    sd_token = nusc.sample[sample_index]['data']['LIDAR_TOP']
    points = LidarPointCloud.from_file(nusc.get_sample_data_path(sd_token)).points
    labels = raw_to_seg_lookup(mapper)[load_bin_file(os.path.join(nusc.dataroot, nusc.get('lidarseg', sd_token)['filename']))]
    _, boxes, _ = nusc.get_sample_data(sd_token)

    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    ax.set_facecolor('black')
    ax.scatter(points[0], points[1], s=1.0, c=colors[labels], linewidths=0)
    for box in boxes:
        ann = nusc.get('sample_annotation', box.token)
        if category_to_detection_name(box.name) is None or ann['num_lidar_pts'] == 0:
            continue
        corners = box.bottom_corners()[:2]
        ax.plot(*np.append(corners, corners[:, :1], axis=1), color='white', linewidth=0.8)
        front = corners[:, :2].mean(axis=1)
        ax.plot([box.center[0], front[0]], [box.center[1], front[1]], color='white', linewidth=0.8)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m, LIDAR_TOP)')
    ax.set_ylabel('y (m)')
    names = seg_class_names(mapper)
    present = sorted(set(np.unique(labels)) - {0})
    ax.legend(handles=[Patch(color=colors[i], label=names[i]) for i in present], loc='upper right',
              fontsize=7, framealpha=0.8)
    ax.set_title(f"{nusc.get('scene', nusc.sample[sample_index]['scene_token'])['name']}, key frame "
                 f"{sample_index}: {points.shape[1]} points")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
