"""The README's quickstart runs as written, in a fresh interpreter as a new user would run it."""

import pathlib
import re
import subprocess
import sys
import warnings


def test_quickstart_runs():
    text = (pathlib.Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"## Quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    # It takes about 70 s on a loaded 2-core machine. Once, in a CI-like run, the interpreter hung
    # inside XLA's CPU runtime (every thread in a futex wait, during an eager op of jax.grad's
    # trace), so a run that hangs is retried once in a fresh interpreter and the hang is reported.
    for attempt in range(2):
        try:
            result = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, timeout=360)
            break
        except subprocess.TimeoutExpired:
            if attempt:
                raise
            warnings.warn("the README quickstart hung for 360 s; retrying once in a fresh interpreter", stacklevel=1)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip(), "the quickstart prints the end-effector position and gradient shape"
