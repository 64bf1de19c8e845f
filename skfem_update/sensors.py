"""Sensor placement (placeholder)."""
__all__ = ["place_sensors"]
def place_sensors(*a, **k): raise NotImplementedError("place_sensors: not implemented yet")
