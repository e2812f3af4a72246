"""A run's output directory (``--out``): a new run never overwrites, mixes with or silently restarts
an earlier one.

One rule for every trainer: ``out`` must be new or empty; with ``overwrite`` it may hold files of the
same kind of run (``allowed``), which are deleted first; a file of any other name stops the run, so
that ``--overwrite`` never deletes what is not the run's.
"""

from __future__ import annotations

import os
import shutil

import jax


def claim(out, allowed, overwrite: bool, what: str = "a run",
          hint: str = "pass --overwrite to delete it and start again, or choose another --out",
          error: type[Exception] = ValueError) -> None:
    """Make ``out`` ready for a new run of ``what``, or raise ``error`` naming ``--out`` and its entries.

    Only process 0 deletes (a multi-host run shares ``out``); every process checks.
    """
    out = os.fspath(out)
    entries = sorted(os.listdir(out)) if os.path.isdir(out) else []
    if entries and not overwrite:
        raise error(f"--out {out} already holds {what} ({', '.join(entries)}); {hint}")
    foreign = [e for e in entries if e not in allowed]
    if foreign:
        raise error(f"--overwrite: {out} holds files that are not {what}'s ({', '.join(foreign)}); "
                    f"remove them yourself or choose another --out")
    if jax.process_index() == 0:
        for e in entries:
            path = os.path.join(out, e)
            shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    os.makedirs(out, exist_ok=True)
