"""Correlation metrics (placeholder)."""
__all__ = ["mac", "auto_mac", "comac", "pair_modes", "frequency_errors"]
def mac(*a, **k): raise NotImplementedError("mac: not implemented yet")
auto_mac = comac = pair_modes = frequency_errors = mac
