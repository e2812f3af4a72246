"""README.md as a newcomer reads it: every code block runs as written, each in a fresh interpreter.

* Every ``python`` block runs in its own interpreter from the repository root and prints something.
* Every ``bash`` command is one of: ``pip install -e <spec>`` (the extras it names exist in
  pyproject.toml), ``python -m training.reorient`` (run here with fewer iterations and guesses than
  its defaults, the same code path; the full run takes about 2 minutes on 2 cores) or
  ``python -m pytest`` after ``pip install -e ".[dev]"``, which must be exactly what ``.ci/run`` runs.
* The README stays at most 8,000 characters and its links into the repository resolve.
"""

import pathlib
import re
import shlex
import subprocess
import sys
import tomllib

import pytest

ROOT = pathlib.Path(__file__).parent.parent
TEXT = (ROOT / "README.md").read_text()
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", TEXT, re.S)
BASH_BLOCKS = re.findall(r"```bash\n(.*?)```", TEXT, re.S)
TEST_COMMAND = 'pip install -e ".[dev]" && python -m pytest'


def _commands():
    """Every command of the bash blocks, comments stripped, split at ``&&``."""
    for block in BASH_BLOCKS:
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                yield from (part.strip() for part in line.split("&&"))


def test_readme_is_short_and_has_the_expected_blocks():
    assert len(TEXT) <= 8000, f"README.md has {len(TEXT)} characters, at most 8000 allowed"
    assert len(PYTHON_BLOCKS) >= 1 and len(BASH_BLOCKS) >= 2
    assert "python -m training.reorient" in TEXT and TEST_COMMAND in TEXT


@pytest.mark.parametrize("index", range(len(PYTHON_BLOCKS)))
def test_python_block_runs(index):
    block = PYTHON_BLOCKS[index]
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"README python block {index}:\n{block}\n{result.stderr[-3000:]}"
    assert result.stdout.strip(), f"README python block {index} prints nothing"


def test_every_bash_command_is_known():
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    for command in _commands():
        words = shlex.split(command)
        if words[:3] == ["pip", "install", "-e"]:
            spec = words[3]
            assert spec == "." or re.fullmatch(r"\.\[[\w,]+\]", spec), command
            named = set(spec[2:-1].split(",")) if "[" in spec else set()
            assert named <= extras, f"{command}: extras {sorted(named - extras)} not in pyproject.toml"
        else:
            assert command in ("python -m training.reorient", "python -m pytest"), f"unexpected command {command!r}"


def test_the_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    assert TEST_COMMAND in ci.splitlines(), f".ci/run does not run {TEST_COMMAND!r}"


def test_main_job_runs_prints_and_saves_its_plot(tmp_path):
    plot = tmp_path / "reorient.png"
    result = subprocess.run([sys.executable, "-m", "training.reorient", "--iters", "3", "--guesses", "2",
                             "--plot", str(plot)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "achieved" in result.stdout, result.stdout
    assert plot.stat().st_size > 0


def test_links_resolve():
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", TEXT):
        if "://" not in target:
            assert (ROOT / target).exists(), f"README links to {target}, which does not exist"
