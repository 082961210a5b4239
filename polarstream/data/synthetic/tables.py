"""Static nuScenes table records (category, attribute, visibility, sensor) and token making."""
import hashlib

from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES

from polarstream.data.classes import official_category_indices

VERSION = 'v1.0-mini'
LIDAR_CHANNEL = 'LIDAR_TOP'


def make_token(*parts) -> str:
    """Deterministic 32-hex-digit token from its parts."""
    return hashlib.md5('/'.join(str(p) for p in parts).encode()).hexdigest()


def category_records():
    """All 32 official categories with their official lidarseg index."""
    return [{'token': make_token('category', name), 'name': name, 'index': index,
             'description': f'Synthetic-world objects of the nuScenes category {name}.'}
            for name, index in official_category_indices().items()]


def attribute_records():
    return [{'token': make_token('attribute', name), 'name': name,
             'description': f'Attribute {name} derived from the object speed.'} for name in ATTRIBUTE_NAMES]


def visibility_records():
    """The four nuScenes visibility bins; synthetic boxes take theirs from their lidar point count."""
    levels = ['v0-40', 'v40-60', 'v60-80', 'v80-100']
    return [{'token': str(i + 1), 'level': level, 'description': f'visibility of the object is {level} %'}
            for i, level in enumerate(levels)]


def visibility_token(num_points: int) -> str:
    """Visibility bin from the lidar point count (0 -> '1', 1-4 -> '2', 5-19 -> '3', 20+ -> '4')."""
    return '1' if num_points == 0 else '2' if num_points < 5 else '3' if num_points < 20 else '4'


def sensor_record():
    return {'token': make_token('sensor', LIDAR_CHANNEL), 'channel': LIDAR_CHANNEL, 'modality': 'lidar'}
