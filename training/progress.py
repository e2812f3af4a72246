"""The one progress bar of the training and planning CLIs (tqdm, a declared dependency)."""

from __future__ import annotations

from tqdm.auto import tqdm


def bar(total: int, enabled: bool = True, unit: str = "step"):
    """A tqdm bar over ``total`` units; ``enabled=False`` gives a silent bar with the same methods
    (``update(n)``, ``set_postfix_str(text)``, ``close()``), so callers never branch on it."""
    return tqdm(total=total, unit=unit, unit_scale=True, dynamic_ncols=True, disable=not enabled)
