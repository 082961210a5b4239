"""The synthetic validation scenes of the demo: how a dataset was made, and making it if absent."""

import json
import os
from typing import Dict, Optional

from polarstream.data.synthetic.generate import generate_dataset
from polarstream.data.synthetic.settings import DATASET_SIZES, SynthConfig

GENERATOR = 'polarstream synth'
SYNTHETIC_RECORD = 'synthetic.json'  # written by the generator into its dataroot
# What fixes the validation scenes' content (their names come from the devkit's mini_val split).
VALIDATION_KEYS = ('seed', 'keyframes', 'azimuth_steps')
# Without a record of the training data: the validation scenes of ``polarstream synth --size train``.
DEFAULT_VALIDATION = {'seed': SynthConfig.seed, 'keyframes': DATASET_SIZES['train'][2],
                      'azimuth_steps': SynthConfig.azimuth_steps}


def dataset_recipe(dataroot: str, version: str) -> Dict:
    """How the dataset in ``dataroot`` was made: the generator's settings for a synthetic one
    (generator, seed, train_scenes, val_scenes, keyframes, azimuth_steps), else only the path."""
    recipe = {'dataroot': dataroot, 'version': version}
    path = os.path.join(dataroot, SYNTHETIC_RECORD)
    if os.path.isfile(path):
        with open(path) as f:
            config = json.load(f)['config']
        recipe['generator'] = GENERATOR
        recipe.update({key: config[key] for key in
                       ('seed', 'train_scenes', 'val_scenes') + VALIDATION_KEYS[1:]})
    return recipe


def validation_settings(recipe: Optional[Dict]) -> Dict:
    """seed / keyframes / azimuth_steps of a recipe's synthetic world (defaults without one)."""
    if recipe and recipe.get('generator') == GENERATOR:
        return {key: recipe[key] for key in VALIDATION_KEYS}
    return dict(DEFAULT_VALIDATION)


def has_dataset(dataroot: str, version: str) -> bool:
    return os.path.isfile(os.path.join(dataroot, version, 'sample.json'))


def generate_validation_scenes(dataroot: str, settings: Dict, workers: int) -> Dict:
    """Writes only the synthetic world's validation scenes (mini_val) into ``dataroot``; with the
    same settings they are identical to those of a full dataset. Returns the generator summary."""
    config = SynthConfig(dataroot=dataroot, train_scenes=0, val_scenes=2, workers=workers,
                         **{key: settings[key] for key in VALIDATION_KEYS})
    return generate_dataset(config)


def mismatch(dataroot: str, version: str, settings: Dict) -> Optional[str]:
    """Why the dataset in ``dataroot`` is not the world of ``settings`` (None when it is)."""
    found = dataset_recipe(dataroot, version)
    if found.get('generator') != GENERATOR:
        return f'{dataroot} is not a synthetic dataset made by {GENERATOR}'
    differ = [f'{key} {found[key]} (expected {settings[key]})' for key in VALIDATION_KEYS
              if found[key] != settings[key]]
    return f'{dataroot} has ' + ', '.join(differ) if differ else None
