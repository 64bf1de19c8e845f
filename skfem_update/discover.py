"""Missing-effect discovery (placeholder)."""
__all__ = ["discover", "DiscoveryReport", "Effect"]
class DiscoveryReport: pass
class Effect: pass
def discover(*a, **k): raise NotImplementedError("discover: not implemented yet (missing-effect discovery)")
