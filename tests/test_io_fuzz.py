"""A small run of benchmarks/fuzz_readers.py: mutated UFF, CSV and .mat files from the library's writers
end in a DataFileError or a sound reading; no garbage, other exception, crash or hang."""
import importlib.util
import os
import sys

import pytest

pytest.importorskip("pyuff")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def fuzz_module():
    spec = importlib.util.spec_from_file_location("fuzz_readers", os.path.join(ROOT, "benchmarks", "fuzz_readers.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_readers"] = mod          # the forked readers pickle its classes
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("fuzz_readers", None)


def test_fuzz_readers_small_run(fuzz_module):
    out = fuzz_module.fuzz(n=150, seed=7, bases=6, timeout=20.0)
    for fmt, t in out["table"].items():
        assert sum(t[c] for c in fuzz_module.CLASSES) == 50, (fmt, t)
        assert t["rejected (DataFileError)"] > 25, (fmt, t)     # most mutations break the format
        bad = {c: t[c] for c in ("rejected (plain ValueError)", "garbage", "wrong exception", "crash", "hang")}
        assert not any(bad.values()), (fmt, t, dict(out["examples"]))
        assert out["roundtrip"][fmt, True] == 6                 # the clean files read back exactly


def test_fuzz_real_exports_small_run(fuzz_module):
    """Mutated real exports (datasets 55 and 2414, binary 58b in a mixed file): a DataFileError or a sound reading."""
    out = fuzz_module.fuzz_real(n=60, seed=3, timeout=20.0)
    t = out["table"]["uff"]
    assert sum(t[c] for c in fuzz_module.CLASSES) == 60
    assert out["roundtrip"]["uff", True] == len(fuzz_module.REAL_UFF)     # each clean file agrees with the census
    bad = {c: t[c] for c in ("rejected (plain ValueError)", "garbage", "wrong exception", "crash", "hang")}
    assert not any(bad.values()), (t, dict(out["examples"]))
