"""Reports: PyVista maps (off-screen), matplotlib plots, ``summary.json``, ``index.html``.

Modules: :mod:`.report` (:func:`report`: the report folder), :mod:`.viz` (PyVista maps of
parameter changes, mode shapes and effects), :mod:`.plots` (matplotlib figures).
"""
