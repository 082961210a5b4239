"""The README's Python snippets run as printed and show what they say."""

import contextlib
import io
import pathlib
import re

README = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
SNIPPETS = re.findall(r"```python\n(.*?)```", README, re.S)


def _output(snippet: str) -> str:
    shown = io.StringIO()
    with contextlib.redirect_stdout(shown):
        exec(compile(snippet, "README.md", "exec"), {})
    return shown.getvalue()


def test_the_readme_has_the_streaming_and_the_native_ops_snippets():
    assert len(SNIPPETS) == 2
    assert "StreamingRuntime" in SNIPPETS[0] and "ops.pillar_index" in SNIPPETS[1]


def test_the_streaming_snippet_prints_every_sector():
    lines = _output(SNIPPETS[0]).splitlines()
    assert [line.split()[0] for line in lines] == ["0", "1", "2", "3"]
    assert all(line.endswith(" ms") for line in lines)


def test_the_native_ops_snippet_keeps_every_point_and_says_so():
    shown = _output(SNIPPETS[1]).strip()
    found = re.fullmatch(r"(\d+) pillars, canvas \(1, 64, 512, 512\), 250000 of 250000 points kept",
                         shown)
    assert found and 100_000 < int(found.group(1)) <= 250_000, shown
