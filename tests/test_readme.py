"""The README's quickstart runs as written, in a fresh interpreter as a new user would run it."""

import pathlib
import re
import subprocess
import sys


def test_quickstart_runs():
    text = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"## Quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    # About 40 s on a 2-core machine. It used to hang in about 1 run in 4 there: jaxlib 0.10.2's
    # batched LAPACK Cholesky deadlocked the CPU thread pool (jaxvm.linalg.spd_solve_columns
    # replaced it); a hang now fails the test instead of being retried.
    result = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, timeout=360)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip(), "the quickstart prints the end-effector position and gradient shape"
