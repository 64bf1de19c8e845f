"""The paper's structures as VTU files: installed as package data ``skfem_update.gallery.meshes``.

Loaded by :mod:`skfem_update.gallery`; written by ``make_meshes.py`` in this folder.
"""
