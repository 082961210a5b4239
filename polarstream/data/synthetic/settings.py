"""What ``polarstream synth`` generates: the dataset size presets and :class:`SynthConfig`
(torch- and devkit-free, so the command line's options import quickly)."""
from dataclasses import dataclass

# (train scenes, val scenes, key frames per scene)
DATASET_SIZES = {'tiny': (1, 2, 3), 'small': (2, 2, 10), 'train': (8, 2, 40)}


@dataclass(frozen=True)
class SynthConfig:
    """What to generate.

    train_scenes: 0..8 (mini_train names); val_scenes: 0 or 2 (mini_val names; the devkit's
    segmentation evaluators need both val scenes); keyframes: key frames per scene (>= 2);
    azimuth_steps: lidar firings per revolution (1084 is nuScenes-like; fewer = smaller files).
    """
    dataroot: str
    train_scenes: int = 8
    val_scenes: int = 2
    keyframes: int = 40
    seed: int = 0
    workers: int = 1
    azimuth_steps: int = 1084
    overwrite: bool = False

    def validate(self):
        from nuscenes.utils.splits import mini_train, mini_val

        if not 0 <= self.train_scenes <= len(mini_train):
            raise ValueError(f'train_scenes must be in 0..{len(mini_train)} (the devkit mini_train split)')
        if self.val_scenes not in (0, len(mini_val)):
            raise ValueError(f'val_scenes must be 0 or {len(mini_val)}: the devkit evaluators read every '
                             'scene of mini_val')
        if self.train_scenes + self.val_scenes == 0:
            raise ValueError('nothing to generate: train_scenes + val_scenes is 0')
        if self.keyframes < 2:
            raise ValueError('keyframes must be >= 2 (velocities need two annotations per object)')
        if self.workers < 1:
            raise ValueError('workers must be >= 1')
