"""SB-EBE updating loop (placeholder)."""
__all__ = ["update", "UpdateResult", "UpdateNotConverged"]
class UpdateResult: pass
class UpdateNotConverged(RuntimeError): pass
def update(*a, **k): raise NotImplementedError("update: not implemented yet")
