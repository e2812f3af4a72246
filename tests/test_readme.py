"""The README's quickstart runs as written."""

import pathlib
import re


def test_quickstart_runs():
    text = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"## Quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    exec(compile(block, "README.md", "exec"), {})
