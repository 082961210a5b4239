"""``StageTimer``: one span per stage between its marks; skipped stages take no time."""

import time

import pytest
import torch

from polarstream.streaming.timing import StageTimer


def test_skipped_stages_take_no_time_and_the_marks_must_cover_every_stage(rng):
    period = float(rng.uniform(10, 100))
    timer = StageTimer(torch.device("cpu"), 4, period)
    timer.start()
    time.sleep(0.002)
    timer.mark()
    time.sleep(0.002)
    timer.mark()
    timer.skip(2)
    timing = timer.finish()
    assert timing.pillarization >= 2 and timing.backbone >= 2
    assert timing.heads == 0 and timing.postprocess == 0
    assert timing.runtime == pytest.approx(timing.pillarization + timing.backbone)
    assert timing.capture == period / 4
    timer.start()
    timer.skip(3)
    with pytest.raises(RuntimeError, match="expected 5 marks, got 4"):
        timer.finish()
