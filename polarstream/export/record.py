"""The record shipped beside a weights file: how the weights were trained and what they score.

JSON (``RECORD_FORMAT``, version 1)::

    {"format", "version",
     "weights":    {"file", "sha256", "bytes", "dtype": "float16", "float32_keys"},
     "command":    the exact training command (as given to the exporter),
     "card":       the accelerator the training ran on,
     "duration_s": the training's wall time in seconds,
     "data":       the dataset recipe (for the synthetic world: generator, seed, train_scenes,
                   val_scenes, keyframes, azimuth_steps; always dataroot and version),
     "training":   {"seed", "checkpoint", "options", "progress"} from the training checkpoint,
     "model":      {"sectors", "context", "parameters"},
     "evaluation": the scores of the validation split (see below),
     "demo_evaluations": the same for the key frames ``polarstream demo`` streams by default
                   on each device (empty when not scored),
     "export_command"}

An evaluation is {"split", "samples", "split_samples", "sample_tokens", "sectors", "context",
"nsweeps", "device", "device_name", "seconds", "scores": {mAP, NDS, mIoU, PQ}, "metrics": the
devkit summary, "latency": mean ms per sector}.

The weights file carries the same record (without "weights") as its metadata.
"""

import hashlib
import json
import os
from typing import Dict

RECORD_FORMAT = 'polarstream-weights-record'
RECORD_VERSION = 1
TRAINING_FIELDS = ('command', 'card', 'duration_s')


def file_sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            digest.update(block)
    return digest.hexdigest()


def write_record(path: str, metadata: Dict, weights_path: str, float32_keys) -> Dict:
    """Writes the record of ``weights_path`` (its metadata plus the file's identity)."""
    record = {'format': RECORD_FORMAT, 'version': RECORD_VERSION,
              'weights': {'file': os.path.basename(weights_path), 'sha256': file_sha256(weights_path),
                          'bytes': os.path.getsize(weights_path), 'dtype': 'float16',
                          'float32_keys': list(float32_keys)},
              **metadata}
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, 'w') as f:
        json.dump(record, f, indent=2)
        f.write('\n')
    return record


def missing_fields(metadata: Dict):
    """Names of the record's training fields that were not given."""
    return [key for key in TRAINING_FIELDS if metadata.get(key) is None]
