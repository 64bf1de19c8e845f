"""The paper's structures (Sec. V of Farhat & Hemez 1993) as ready models.

>>> import skfem_update as su
>>> su.gallery.paper_truss().ndofs
44
"""
from .paper import (PAPER_MESHES, build_paper_cantilever2d, build_paper_cantilever3d, build_paper_truss, mesh_path,
                    paper_cantilever2d, paper_cantilever3d, paper_truss, paper_truss_geometry)

__all__ = ["paper_truss", "paper_cantilever2d", "paper_cantilever3d", "paper_truss_geometry", "build_paper_truss",
           "build_paper_cantilever2d", "build_paper_cantilever3d", "mesh_path", "PAPER_MESHES"]
