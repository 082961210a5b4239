"""The sector step's profiler ranges: known names only, none under torch.compile."""

import pytest
import torch
from torch.profiler import ProfilerActivity, profile

from polarstream.models.inference.stages import STAGE_PREFIX, STAGES, stage


def test_a_stage_is_a_profiler_range_and_an_unknown_one_raises():
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        with stage("decode"):
            torch.ones(3).sin()
    names = [e.name for e in prof.events()]
    assert STAGE_PREFIX + "decode" in names
    (decode,) = [e for e in prof.events() if e.name == STAGE_PREFIX + "decode"]
    assert any(child.name == "aten::sin" for child in decode.cpu_children)
    with pytest.raises(ValueError, match="unknown stage 'decoding'"):
        stage("decoding")
    assert len(set(STAGES)) == len(STAGES)


def test_compiled_code_has_no_range_and_no_graph_break():
    def f(x):
        with stage("heads"):
            return x.sin() + 1

    explained = torch._dynamo.explain(f)(torch.randn(4))
    assert explained.graph_count == 1 and explained.graph_break_count == 0
    torch.testing.assert_close(torch.compile(f, fullgraph=True)(torch.zeros(2)), torch.ones(2))
