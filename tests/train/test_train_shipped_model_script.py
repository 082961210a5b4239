"""scripts/train_shipped_model.sh end to end on the tiny dataset with the narrow network."""

import json
import os
import subprocess
import sys

from polarstream.models.shipped_weights import load_weights

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_script_trains_exports_and_records_the_run(tiny_dataroot, tmp_path):
    weights = tmp_path / "weights.pt"
    env = dict(os.environ, PYTHON=sys.executable, DEVICE="cpu", PRESET="small", SIZE="tiny",
               EPOCHS="1", BATCH="1", WORKERS="0", MAX_STEPS="2", SECTORS="2",
               CONTEXT="trailing", DATA=tiny_dataroot, RUN=str(tmp_path / "run"),
               WEIGHTS=str(weights), SECTOR_COUNTS="1", OMP_NUM_THREADS="1")
    subprocess.run(["bash", os.path.join(ROOT, "scripts", "train_shipped_model.sh")], env=env,
                   check=True, capture_output=True, text=True, timeout=600)
    record = json.loads((tmp_path / "weights.json").read_text())
    assert record["command"].endswith("--sectors 2 --context trailing --epochs 1 --batch-size 1 "
                                      "--lr 0.004 --workers 0 --eval-every 0 --device cpu "
                                      "--max-steps 2")
    assert record["card"].startswith("CPU: ") and record["duration_s"] >= 0
    assert record["training"]["progress"]["step"] == 2
    assert [e["sectors"] for e in record["evaluation_by_sectors"]] == [1]
    model, _ = load_weights(str(weights))
    assert (model.config.num_sectors, model.config.context.value) == (2, "trailing")
