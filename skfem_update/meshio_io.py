"""Reading and writing skeletal structures with meshio (placeholder until implemented)."""
__all__ = ["read_skeletal", "write_skeletal"]


def read_skeletal(path, **kwargs):
    raise NotImplementedError("read_skeletal is not implemented yet")


def write_skeletal(path, model, **kwargs):
    raise NotImplementedError("write_skeletal is not implemented yet")
