"""Reports (placeholder)."""
__all__ = ["report"]
def report(*a, **k): raise NotImplementedError("report: not implemented yet")
