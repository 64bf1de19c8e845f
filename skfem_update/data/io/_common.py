"""Helpers shared by the readers (not public)."""
from __future__ import annotations

import os

from ..modal import ModalData
from ...errors import DataFileError

__all__ = ["build_modal_data", "existing_file"]


def existing_file(path, kind: str) -> str:
    """``os.fspath(path)``; FileNotFoundError naming the format if it does not exist, DataFileError if a folder."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise FileNotFoundError(f"{kind} file not found: {p}")
    if os.path.isdir(p):
        raise DataFileError(p, "", f"is a folder, not a {kind} file")
    return p


def build_modal_data(path, where: str = "", **kwargs) -> ModalData:
    """``ModalData(**kwargs)``; a ValueError of its checks becomes a :class:`DataFileError` naming the file."""
    try:
        return ModalData(**kwargs)
    except ValueError as e:
        raise DataFileError(path, where, f"the data read do not form valid modal data: {e}") from e
