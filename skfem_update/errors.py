"""The one exception raised for a bad input file (modal data or a mesh), with where and why."""
from __future__ import annotations

import os

__all__ = ["DataFileError"]


class DataFileError(ValueError):
    """A data file that cannot be read as modal data, with where and why.

    Parameters
    ----------
    path : str or path-like
        The file.
    where : str
        The place in the file: ``"line 12"``, ``"dataset 55 record 3 (lines 20-31)"``,
        ``"variable 'psiExp_m'"``; empty when the problem is the file as a whole.
    problem : str
        What is wrong, in words.

    Attributes
    ----------
    path, where, problem : str

    Examples
    --------
    >>> e = DataFileError("test.csv", "line 3", "shape value 'abc' is not a number")
    >>> print(e)
    test.csv, line 3: shape value 'abc' is not a number
    >>> isinstance(e, ValueError), e.where
    (True, 'line 3')
    """

    def __init__(self, path, where: str, problem: str):
        self.path = os.fspath(path) if path is not None else ""
        self.where = str(where or "")
        self.problem = str(problem)
        head = ", ".join(x for x in (self.path, self.where) if x)
        super().__init__(f"{head}: {self.problem}" if head else self.problem)

    def __reduce__(self):
        return (type(self), (self.path, self.where, self.problem))
