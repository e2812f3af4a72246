"""The README's quickstart runs as written, in a fresh interpreter as a new user would run it."""

import pathlib
import re
import subprocess
import sys


def test_quickstart_runs():
    text = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"## Quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    result = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip(), "the quickstart prints the end-effector position and gradient shape"
