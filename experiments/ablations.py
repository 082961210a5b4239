"""The paper's ablations, each trained with one shared schedule and scored by the devkit:

- ``head`` (Tab. 4, full sweep): range-stratified conv + norm and feature undistortion on / off on
  polar pillars, and Cartesian pillars with the plain head;
- ``strata`` (supplementary): the number of strata S of the stratified conv and norm;
- ``fusion`` (supplementary): global against stateful panoptic fusion, each with and without
  stateful NMS (``NMSMode.SECTOR``: each sector's NMS alone), for n = 2..32, one CPx2 model
  trained with ``--train-sectors`` (both are post-processing: no retraining).

Writes ``<out>/ablations.json`` and ``<out>/ablations.md`` (ours beside the paper's nuScenes
numbers, which are for orientation only).

Usage: python experiments/ablations.py --dataroot data/synthetic --out runs/ablations
       [--studies head strata fusion] [--epochs 4] [--device cuda] [--small --max-steps N]
"""

import argparse
import os
from dataclasses import replace
from typing import Dict, List, Optional, Tuple

from nuscenes import NuScenes

from methods import (METHOD_BY_NAME, Schedule, add_schedule_arguments, load_trained,
                     schedule_from_args, stream_and_score, train_method, write_results)
from paper_reference import FUSION_SECTORS, FUSION_TABLE, HEAD_ABLATION, STRATA, STRATA_MAP
from polarstream.models import ModelConfig, PolarStreamModel
from polarstream.models.config import NMSMode, PanopticFusion
from polarstream.models.registry import network_config, preset_defaults

STUDIES = ("head", "strata", "fusion")
# Tab. 4 variants: (name, stratified conv + norm, feature undistortion).
HEAD_VARIANTS = (("plain", False, False), ("stratified", True, False),
                 ("undistortion", False, True), ("both", True, True))


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_schedule_arguments(parser)
    parser.add_argument("--studies", nargs="+", default=list(STUDIES), choices=STUDIES)
    parser.add_argument("--strata", type=int, nargs="+", default=list(STRATA))
    parser.add_argument("--fusion-sectors", type=int, nargs="+", default=list(FUSION_SECTORS))
    parser.add_argument("--train-sectors", type=int, default=4,
                        help="sectors of the CPx2 model of the fusion study (default: %(default)s)")
    return parser.parse_args(argv)


def base_config(method_name: str, sectors: int, schedule: Schedule) -> ModelConfig:
    method = METHOD_BY_NAME[method_name]
    return network_config(method.network(schedule.small), sectors, method.context)


def with_head(config: ModelConfig, stratified: bool, undistortion: bool,
              strata: Optional[int] = None) -> ModelConfig:
    detection = replace(config.detection, stratified_offset=stratified,
                        stratified_shared_norm=stratified, feature_undistortion=undistortion,
                        num_strata=strata or config.detection.num_strata)
    return replace(config, detection=detection)


def strata_configs(strata: List[int], schedule: Schedule) -> Dict[int, ModelConfig]:
    """The polar full-sweep network with each stratum count; raises before any training when a
    count does not divide the head's range columns."""
    base = base_config("polar", 1, schedule)
    configs = {}
    for count in strata:
        try:
            configs[count] = with_head(base, True, True, count)
        except ValueError as error:
            raise ValueError(f"--strata {count}: {error}") from error
    return configs


class Runner:
    """Trains and scores the variants of one run folder with one schedule."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.schedule = schedule_from_args(args)
        self.nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)

    def trained(self, name: str, method_name: str, sectors: int, config: ModelConfig) -> PolarStreamModel:
        run_dir = os.path.join(self.args.out, "runs", name)
        return load_trained(train_method(METHOD_BY_NAME[method_name], sectors, self.schedule,
                                         run_dir, config))

    def score(self, model: PolarStreamModel, method_name: str, name: str,
              sectors: int) -> Dict[str, float]:
        method = METHOD_BY_NAME[method_name]
        nsweeps = preset_defaults(method.network(self.schedule.small))["nsweeps"]
        return stream_and_score(model, sectors, model.config.context, self.schedule,
                                os.path.join(self.args.out, "streams", f"{name}_n{sectors}"),
                                self.nusc, nsweeps)


def head_study(runner: Runner) -> List[Dict]:
    rows = []
    variants: List[Tuple[str, str, bool, bool]] = [("polar", *v) for v in HEAD_VARIANTS]
    variants.append(("cartesian", "plain", False, False))
    for grid, name, stratified, undistortion in variants:
        config = base_config(grid, 1, runner.schedule)
        if grid == "polar":
            config = with_head(config, stratified, undistortion)
        label = f"head_{grid}_{name}"
        scores = runner.score(runner.trained(label, grid, 1, config), grid, label, 1)
        # The paper trained these variants without the segmentation head except "both".
        paper = (HEAD_ABLATION.get((grid, True, True, stratified, undistortion))
                 or HEAD_ABLATION.get((grid, False, True, stratified, undistortion)))
        rows.append({"study": "head", "variant": f"{grid} {name}", **scores,
                     "paper_mAP": None if paper is None else paper[1],
                     "paper_mIoU": None if paper is None else paper[2]})
    return rows


def strata_study(runner: Runner) -> List[Dict]:
    rows = []
    for strata, config in strata_configs(runner.args.strata, runner.schedule).items():
        label = f"strata_{strata}"
        scores = runner.score(runner.trained(label, "polar", 1, config), "polar", label, 1)
        paper = STRATA_MAP[STRATA.index(strata)] if strata in STRATA else None
        rows.append({"study": "strata", "variant": f"S={strata}", **scores, "paper_mAP": paper})
    return rows


def fusion_study(runner: Runner) -> List[Dict]:
    n = runner.args.train_sectors
    model = runner.trained(f"fusion_cpx2_n{n}", "cpx2", n, base_config("cpx2", n, runner.schedule))
    rows = []
    for fusion in (PanopticFusion.GLOBAL, PanopticFusion.STATEFUL):
        for stateful_nms in (True, False):
            nms_mode = model.config.postprocess.nms_mode if stateful_nms else NMSMode.SECTOR
            config = replace(model.config, postprocess=replace(
                model.config.postprocess, panoptic_fusion=fusion, nms_mode=nms_mode))
            variant = PolarStreamModel(config)
            variant.load_state_dict(model.state_dict())
            name = f"{fusion.value} fusion" + ("" if stateful_nms else ", no stateful NMS")
            for sectors in runner.args.fusion_sectors:
                scores = runner.score(variant, "cpx2", f"fusion_{fusion.value}_{nms_mode.value}",
                                      sectors)
                paper = FUSION_TABLE[(fusion.value, stateful_nms)]
                rows.append({"study": "fusion", "variant": name, "sectors": sectors, **scores,
                             "paper_PQ": paper[FUSION_SECTORS.index(sectors)]
                             if sectors in FUSION_SECTORS else None})
    return rows


def markdown(rows: List[Dict], args: argparse.Namespace) -> str:
    fmt = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
    paper = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    lines = [f"Data: `{args.dataroot}`; device: {args.device}; schedule: {args.epochs} epochs, "
             f"batch {args.batch_size}, lr {args.lr}" + (f", at most {args.max_steps} steps"
                                                          if args.max_steps else "")
             + ". Paper: the authors' nuScenes numbers, for orientation only.", "",
             "| study | variant | n | mAP | NDS | mIoU | PQ | paper |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        reference = r.get("paper_PQ", r.get("paper_mAP"))
        lines.append(f"| {r['study']} | {r['variant']} | {r.get('sectors', 1)} | {fmt(r['mAP'])} | "
                     f"{fmt(r['NDS'])} | {fmt(r['mIoU'])} | {fmt(r['PQ'])} | {paper(reference)} |")
    lines.append("")
    lines.append("paper column: det mAP (head, strata) or PQ (fusion). The paper's head variants "
                 "other than polar 'both' and Cartesian 'plain' were trained without the "
                 "segmentation head; ours all train detection and segmentation.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    args = parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    if "strata" in args.studies:
        strata_configs(args.strata, schedule_from_args(args))  # fail before the first training
    runner = Runner(args)
    studies = {"head": head_study, "strata": strata_study, "fusion": fusion_study}
    rows = [row for study in args.studies for row in studies[study](runner)]
    write_results(args, "ablations", rows, markdown(rows, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
