"""Progress bars (tqdm) for long updates: shown when asked, or by default only on a terminal."""
from __future__ import annotations

import sys

__all__ = ["progress_bar"]


def progress_bar(progress: bool | None, total: int | None, desc: str):
    """A tqdm bar when ``progress`` (None: only when stderr is a terminal), else None; ``total``
    None is open-ended."""
    show = progress if progress is not None else bool(getattr(sys.stderr, "isatty", lambda: False)())
    if not show:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, leave=False)
