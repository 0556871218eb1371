"""Progress bars: one library (tqdm) and one rule for when they show.

``progress=None`` (the default of every command and function that takes it) shows a bar when
stderr is a terminal and the environment variable ``CI`` is not set; ``True`` and ``False``
force it on or off. A bar that does not show is tqdm's disabled bar, which costs nothing.
"""

from __future__ import annotations

import os
import sys
from typing import Any

__all__ = ["progress_bar", "wanted"]


def wanted(progress: bool | None) -> bool:
    """Whether to show a bar: ``progress``, or for ``None``, a terminal outside CI."""
    if progress is None:
        return sys.stderr.isatty() and not os.environ.get("CI")
    return bool(progress)


def progress_bar(total: int, desc: str, unit: str, progress: bool | None, **options: Any) -> Any:
    """A tqdm bar on stderr (disabled unless :func:`wanted`); ``options`` go to tqdm.

    ``tqdm.auto`` (a widget in Jupyter) is imported only for a bar that shows: in a notebook
    without ipywidgets, importing it warns on stderr.
    """
    if not wanted(progress):
        from tqdm import tqdm as disabled

        return disabled(total=total, disable=True)
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, **options)
