"""Accuracy parity of the static mode in low precision against the float32 staged runtime.

Streams a split twice with the same weights: the reference (the float32 inference form, the staged
runtime) and the candidate (the inference form in ``--precision``, the static mode with
``--max-points``), each scored by the devkit. Reports both headline scores and their deltas,
the share of the reference's boxes that the candidate keeps (same class, centre within
``--match-m`` metres) and the share of points with the same label. Writes ``parity.json`` into
``--out``. Usage::

    python experiments/precision_parity.py --dataroot data/synthetic-train \\
        --checkpoint polarstream/weights/polarstream_paper_n4.pt --precision bf16 \\
        --max-points 200000 --device cuda --out runs/parity
"""

import argparse
import json
import os
from typing import Dict

import numpy as np
import torch

from polarstream.eval.evaluate import headline_metrics
from polarstream.models.inference import PRECISIONS, inference_model
from polarstream.models.shipped_weights import load_any_model, training_options, read_model_file
from polarstream.streaming.dataset_stream import (stream_and_score, stream_nsweeps,
                                                  streaming_dataset)


def box_agreement(reference: Dict, candidate: Dict, match_m: float) -> float:
    """Share of the reference's boxes with a candidate box of the same class and sample whose
    centre is within ``match_m`` metres (each candidate box matched once)."""
    total = matched = 0
    for token, boxes in reference.items():
        free = list(candidate.get(token, []))
        for box in boxes:
            total += 1
            same = [i for i, b in enumerate(free) if b["detection_name"] == box["detection_name"]]
            if not same:
                continue
            dist = [np.hypot(*np.subtract(free[i]["translation"][:2], box["translation"][:2]))
                    for i in same]
            best = int(np.argmin(dist))
            if dist[best] <= match_m:
                matched += 1
                free.pop(same[best])
    return matched / total if total else 1.0


def label_agreement(reference: str, candidate: str, split: str) -> float:
    """Share of points with the same lidarseg label in two results folders."""
    folder = os.path.join(reference, "lidarseg", split)
    same = total = 0
    for name in sorted(f for f in os.listdir(folder) if f.endswith(".bin")):
        a = np.fromfile(os.path.join(folder, name), dtype=np.uint8)
        b = np.fromfile(os.path.join(candidate, "lidarseg", split, name), dtype=np.uint8)
        same += int((a == b).sum())
        total += a.size
    return same / total if total else 1.0


def parity(args: argparse.Namespace) -> Dict:
    from nuscenes import NuScenes

    device = torch.device(args.device)
    contents = read_model_file(args.checkpoint)
    model = load_any_model(args.checkpoint).model.to(device).eval()
    nsweeps = stream_nsweeps(None, model.config, training_options(contents))
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    dataset = streaming_dataset(args.dataroot, args.version, args.split, model.config, nsweeps,
                                args.cache_dir, nusc)
    indices = range(len(dataset) if args.max_samples is None
                    else min(args.max_samples, len(dataset)))
    runs = {"reference": (inference_model(model, torch.float32), None),
            "candidate": (inference_model(model, PRECISIONS[args.precision]), args.max_points)}
    scores, results = {}, {}
    for name, (network, max_points) in runs.items():
        out = os.path.join(args.out, name)
        scored = stream_and_score(network, nusc, dataset, indices, out, device,
                                  max_points=max_points)
        scores[name] = headline_metrics(scored.metrics)
        with open(os.path.join(out, "detection_results.json")) as f:
            results[name] = json.load(f)["results"]
    report = {
        "checkpoint": args.checkpoint, "split": args.split, "samples": len(indices),
        "device": device.type, "reference": "fp32 staged runtime",
        "candidate": f"{args.precision} static mode (max_points={args.max_points})",
        "scores": scores,
        "deltas": {k: scores["candidate"][k] - scores["reference"][k] for k in scores["reference"]},
        "box_agreement": box_agreement(results["reference"], results["candidate"], args.match_m),
        "label_agreement": label_agreement(os.path.join(args.out, "reference"),
                                           os.path.join(args.out, "candidate"), args.split),
        "match_m": args.match_m}
    with open(os.path.join(args.out, "parity.json"), "w") as f:
        json.dump(report, f, indent=1)
    return report


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--version", default="v1.0-mini")
    parser.add_argument("--split", default="mini_val")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--precision", default="bf16", choices=tuple(PRECISIONS))
    parser.add_argument("--max-points", type=int, required=True,
                        help="the static mode's points per sector (must cover the largest)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--max-samples", type=int, help="the first key frames only")
    parser.add_argument("--match-m", type=float, default=0.1)
    parser.add_argument("--cache-dir")
    parser.add_argument("--out", required=True)
    report = parity(parser.parse_args())
    for key in ("scores", "deltas"):
        print(key, json.dumps(report[key]))
    print(f"boxes kept: {report['box_agreement']:.4f}, labels equal: "
          f"{report['label_agreement']:.4f}")


if __name__ == "__main__":
    main()
