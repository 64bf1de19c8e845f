"""Time of one off-screen parameter map of the paper's V.A truss (51 members, truth, 7 sensors).

Speed is measured here, not asserted in the tests:
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow python benchmarks/bench_render.py``.
"""
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from skfem_update.reporting import viz  # noqa: E402


def truss10():
    nodes = np.array([[10.0 * i, 0.0] for i in range(11)] + [[10.0 * i, 10.0] for i in range(11)])
    m = []
    for k in range(1, 11):
        m += [(k - 1, k), (10 + k, 11 + k), (k - 1, 10 + k), (k - 1, 11 + k), (10 + k, k)]
    m.append((10, 21))
    return nodes, np.array(m)


def main(repeat=5):
    nodes, members = truss10()
    v = np.zeros(51)
    v[23], v[45] = -0.33, 1.0
    sensors = [(nodes[n], d) for n, d in [(3, (1, 0)), (8, (1, 0)), (15, (1, 0)), (2, (0, 1)),
                                           (6, (0, 1)), (13, (0, 1)), (19, (0, 1))]]
    with tempfile.TemporaryDirectory() as tmp:
        viz.render_parameter_map(nodes, members, "line", v, Path(tmp) / "warm.png", window_size=(600, 400))
        times = []
        for k in range(repeat):
            t0 = time.perf_counter()
            viz.render_parameter_map(nodes, members, "line", v, Path(tmp) / f"a{k}.png", truth=v, sensors=sensors,
                                     title="V.A: A")
            times.append(time.perf_counter() - t0)
    print(f"render_parameter_map, V.A truss 1400x800: median {np.median(times):.3f} s, "
          f"min {min(times):.3f} s over {repeat} runs")


if __name__ == "__main__":
    main()
