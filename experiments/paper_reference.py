"""The numbers the PolarStream paper (NeurIPS 2021) reports on the real nuScenes validation split.

They are printed beside this project's results for orientation only: ours come from other data
(the synthetic world unless a user points the experiments at real nuScenes), other schedules and
other hardware, so the two columns are never the same measurement. ``None``: not reported.
"""

from polarstream.data.sectors import SECTOR_COUNTS as SECTORS  # n = 1, 2, 4, 8, 16, 32

# Tab. 1 (streaming methods), per method and metric: values for n = 1, 2, 4, 8, 16, 32 (percent).
STREAMING_TABLE = {
    "cartesian": {"PQ": (67.8, 66.8, 67.6, 65.5, 64.1, 59.8),
                  "mIoU": (72.1, 71.5, 70.9, 70.2, 68.6, 65.7),
                  "mAP": (52.3, 51.3, 54.9, 49.7, 52.4, 47.6),
                  "NDS": (60.7, 60.3, 62.0, 57.9, 59.5, 57.1)},
    "han": {"PQ": (None, 66.3, 67.4, 66.2, 64.6, 61.6),
            "mIoU": (None, 70.6, 71.5, 70.1, 69.2, 66.5),
            "mAP": (None, 50.9, 52.9, 53.8, 52.7, 50.6),
            "NDS": (None, 59.6, 60.3, 60.8, 60.3, 58.0)},
    "strobe": {"PQ": (63.8, 65.2, 66.2, 65.2, 62.9, 59.5),
               "mIoU": (69.2, 69.7, 69.8, 69.6, 67.6, 65.6),
               "mAP": (46.9, 48.7, 49.4, 47.9, 45.4, 42.0),
               "NDS": (53.8, 54.6, 51.5, 48.9, 47.1, 44.8)},
    "polar": {"PQ": (68.7, 68.6, 67.7, 66.2, 63.9, 60.3),
              "mIoU": (73.4, 73.4, 72.5, 70.8, 69.5, 67.1),
              "mAP": (51.2, 52.1, 51.9, 52.5, 51.9, 46.7),
              "NDS": (60.0, 61.4, 61.4, 60.9, 60.3, 55.8)},
    "cpx1": {"PQ": (None, 68.6, 69.0, 68.1, 66.4, 63.4),
             "mIoU": (None, 73.3, 73.7, 72.6, 71.6, 70.0),
             "mAP": (None, 52.2, 53.6, 52.4, 52.3, 49.3),
             "NDS": (None, 60.3, 61.2, 60.8, 60.4, 58.8)},  # Tab. 3 (context padding ablation)
    "cpx2": {"PQ": (None, 68.8, 69.6, 68.8, 69.2, 68.3),
             "mIoU": (None, 73.5, 74.2, 73.4, 73.8, 73.1),
             "mAP": (None, 51.5, 53.2, 52.7, 53.9, 52.4),
             "NDS": (None, 60.3, 61.2, 60.9, 61.4, 60.0)},
}

# Supplementary, panoptic fusion variants of PolarStream CPx2: PQ for n = 2, 4, 8, 16, 32.
FUSION_SECTORS = (2, 4, 8, 16, 32)
FUSION_TABLE = {
    ("stateful", False): (67.9, 68.4, 66.5, 64.0, 59.3),  # (fusion, stateful NMS)
    ("stateful", True): (68.1, 68.6, 66.8, 65.0, 60.6),
    ("global", False): (68.3, 69.2, 68.0, 67.4, 65.2),
    ("global", True): (68.8, 69.6, 68.8, 69.2, 68.3),
}

# Tab. 4 (full sweep, n = 1): (grid, seg, det, stratified conv + norm, undistortion) ->
# (runtime ms on the authors' V100, det mAP, seg mIoU).
HEAD_ABLATION = {
    ("polar", True, False, False, False): (29.5, None, 73.2),
    ("polar", False, True, False, False): (38.2, 48.2, None),
    ("polar", False, True, True, False): (38.4, 49.1, None),
    ("polar", False, True, False, True): (38.4, 48.6, None),
    ("polar", False, True, True, True): (38.7, 50.3, None),
    ("polar", True, True, True, True): (44.9, 51.2, 73.4),
    ("cartesian", True, False, False, False): (29.8, None, 72.5),
    ("cartesian", False, True, False, False): (38.1, 50.6, None),
    ("cartesian", False, True, True, True): (38.5, 50.6, None),
    ("cartesian", True, True, False, False): (44.5, 52.3, 72.1),
}

# Supplementary, number of strata (det mAP, detection only, n = 1).
STRATA = (1, 2, 4, 8, 16)
STRATA_MAP = (48.2, 48.1, 48.8, 49.1, 49.2)
