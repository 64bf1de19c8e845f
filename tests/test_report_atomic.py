"""report(): a folder holds one complete report or the previous one (interrupts, full disks, two writers),
every file carries the run id, summary.json is strict JSON, the headline error counts well-paired modes only."""
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_report import fake_result

from skfem_update.reporting import outdir, plots, viz
from skfem_update.reporting.report import report, strict_json

ROOT = Path(__file__).resolve().parents[1]


def _tiny_png(path):
    from PIL import Image
    Image.new("RGB", (4, 4), (200, 30, 30)).save(path)
    return Path(path)


def quick(monkeypatch):
    """Tiny PNGs instead of the PyVista maps and matplotlib figures: these tests are about the folder."""
    monkeypatch.setattr(viz, "render_parameter_map", lambda points, cells, ct, values, path, **kw: _tiny_png(path))
    for name in ("plot_frequency_errors", "plot_mac", "plot_history", "plot_parameter_sets", "plot_orthogonality",
                 "plot_strain_energy", "plot_parameter_changes"):
        at = 2 if name in ("plot_frequency_errors", "plot_mac") else 1          # where the path is
        monkeypatch.setattr(plots, name, lambda *a, _k=at, **kw: _tiny_png(a[_k]))


def leftovers(out: Path):
    return sorted(p.name for p in out.parent.glob(f".{out.name}.skfem-update*"))


def test_every_file_carries_the_run_id(tmp_path, monkeypatch):
    quick(monkeypatch)
    out = report(fake_result(), tmp_path / "o")
    s = json.loads((out / "summary.json").read_text())
    rep = outdir.verify_report(out)
    assert rep["complete"], rep["problems"]
    assert rep["run_id"] == s["run_id"] and len(s["run_id"]) > 20
    pngs = [f for f in s["files"] if f.endswith(".png")]
    assert len(pngs) >= 8 and all(outdir.png_run_id(out / f) == s["run_id"] for f in pngs)
    assert f'<meta name="skfem-update-run" content="{s["run_id"]}">' in (out / "index.html").read_text()
    from PIL import Image
    with Image.open(out / pngs[0]) as im:                      # a standard PNG text chunk
        assert im.text[outdir.PNG_KEY] == s["run_id"]
    assert set(s["report_seconds"]) >= {"changes", "mac", "total"}
    assert leftovers(out) == []


def test_second_report_replaces_the_first_as_a_whole(tmp_path, monkeypatch):
    quick(monkeypatch)
    out = tmp_path / "o"
    report(fake_result(), out)
    (out / "notes.txt").write_text("mine")
    (out / "raw").mkdir()
    (out / "raw" / "data.csv").write_text("1,2")
    first = outdir.verify_report(out)["run_id"]
    report(fake_result(with_optional=False), out)
    rep = outdir.verify_report(out)
    assert rep["complete"] and rep["run_id"] != first
    assert not (out / "strain_energy.png").exists()            # the first report's extra figure went with it
    assert (out / "notes.txt").read_text() == "mine" and (out / "raw" / "data.csv").read_text() == "1,2"
    assert leftovers(out) == []


@pytest.mark.parametrize("where", ["map", "mac", "summary"])
def test_interrupt_leaves_the_previous_report(tmp_path, monkeypatch, where):
    quick(monkeypatch)
    out = tmp_path / "o"
    report(fake_result(), out)
    before = outdir.verify_report(out)
    stop = lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt())
    if where == "map":
        monkeypatch.setattr(viz, "render_parameter_map", stop)
    elif where == "mac":
        monkeypatch.setattr(plots, "plot_mac", stop)
    else:
        import importlib
        monkeypatch.setattr(importlib.import_module("skfem_update.reporting.report"), "_html", stop)
    with pytest.raises(KeyboardInterrupt):
        report(fake_result(with_optional=False), out)
    after = outdir.verify_report(out)
    assert after["complete"] and after["run_id"] == before["run_id"] and after["files"] == before["files"]
    assert leftovers(out) == []


def test_interrupt_of_a_first_report_leaves_none(tmp_path, monkeypatch):
    quick(monkeypatch)
    monkeypatch.setattr(plots, "plot_mac", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        report(fake_result(), tmp_path / "o")
    assert not (tmp_path / "o").exists() and leftovers(tmp_path / "o") == []


@pytest.mark.parametrize("how", ["enospc", "truncated"])
def test_full_disk_keeps_the_previous_report(tmp_path, monkeypatch, how):
    quick(monkeypatch)
    out = tmp_path / "o"
    report(fake_result(), out)
    before = outdir.verify_report(out)
    if how == "enospc":
        def full(*a, **k):
            raise OSError(errno.ENOSPC, "No space left on device")
        monkeypatch.setattr(plots, "plot_history", full)
    else:                                                      # a writer that loses data without a word
        def truncated(h, path, **k):
            p = _tiny_png(path)
            p.write_bytes(p.read_bytes()[:30])
            return p
        monkeypatch.setattr(plots, "plot_history", truncated)
    with pytest.raises(outdir.ReportWriteError, match="the previous report in .* is intact"):
        report(fake_result(), out)
    after = outdir.verify_report(out)
    assert after["complete"] and after["run_id"] == before["run_id"]
    assert all((out / f).stat().st_size > 0 for f in after["files"])
    assert leftovers(out) == []


def test_full_disk_on_a_first_report_says_none_was_written(tmp_path, monkeypatch):
    quick(monkeypatch)
    monkeypatch.setattr(outdir, "_write_bytes", lambda *a: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full")))
    with pytest.raises(outdir.ReportWriteError, match="no report was written"):
        report(fake_result(), tmp_path / "o")
    assert not (tmp_path / "o").exists() and leftovers(tmp_path / "o") == []


def _hold_lock(out):
    p = subprocess.Popen([sys.executable, "-c", ("import time\nfrom skfem_update.reporting.outdir import folder_lock\n"
                          f"with folder_lock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(60)")],
                         stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_writer_is_refused_and_a_dead_ones_lock_taken_over(tmp_path, monkeypatch, caplog):
    quick(monkeypatch)
    out = tmp_path / "o"
    holder = _hold_lock(out)
    try:
        with pytest.raises(outdir.FolderBusyError, match=f"being written by another run: pid {holder.pid}"):
            report(fake_result(), out)
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()
    assert (tmp_path / ".o.skfem-update.lock").exists()              # left by the killed holder
    os.mkdir(tmp_path / ".o.skfem-update-tmp-20260101T000000Z-1-deadbeef")   # and a staging folder
    report(fake_result(), out)
    assert outdir.verify_report(out)["complete"] and leftovers(out) == []
    assert f"took over the lock of pid {holder.pid}" in caplog.text


def test_lock_is_reentrant_in_one_process(tmp_path, monkeypatch):
    quick(monkeypatch)
    out = tmp_path / "o"
    with outdir.folder_lock(out) as info:
        assert info["pid"] == os.getpid() and outdir.holds_lock(out)
        report(fake_result(), out)                                    # the CLI holds the lock around report()
    assert not outdir.holds_lock(out) and not (tmp_path / ".o.skfem-update.lock").exists()


def test_folders_a_report_cannot_replace(tmp_path, monkeypatch):
    quick(monkeypatch)
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    with pytest.raises(ValueError, match="current directory"):
        report(fake_result(), ".")
    with pytest.raises(ValueError, match="current directory"):
        report(fake_result(), tmp_path)
    sub = tmp_path / "o"
    sub.mkdir()
    child = _hold_lock(sub / "inner")
    try:
        with pytest.raises(outdir.FolderBusyError, match="inner"):
            report(fake_result(), sub)
    finally:
        child.kill()
        child.wait()


def test_exchange_swaps_two_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "x").write_text("b")
    if not outdir._exchange(a, b):
        pytest.skip("renameat2(RENAME_EXCHANGE) not available here (two renames are used)")
    assert (a / "x").read_text() == "b" and (b / "x").read_text() == "a"


# ------------------------------------------------------------------ strict JSON (issue 19 item 6)
def _strict_load(text):
    def bad(c):
        raise ValueError(f"non-strict JSON constant {c}")
    return json.loads(text, parse_constant=bad)


def test_summary_is_strict_json_with_null_reasons(tmp_path, monkeypatch):
    quick(monkeypatch)
    res = fake_result()
    res.frequency_error_after = res.frequency_error_after.copy()
    res.frequency_error_after[6] = np.nan                 # measured mode 7 unpaired after updating
    res.unpaired_after = [6]
    base = res.summary
    res.summary = lambda: {**base(), "frequency_error_after": list(res.frequency_error_after),
                           "odd": float("inf")}
    out = report(res, tmp_path)
    s = _strict_load((out / "summary.json").read_text())
    assert s["frequency_error_after"][:3] == [None] * 3 and s["frequency_error_after"][6] is None
    reasons = {g["reason"]: g["entries"] for g in s["null_reasons"]["frequency_error_after"]}
    assert reasons["rigid-body mode (0 Hz): it has no relative frequency error"] == [0, 1, 2]
    assert reasons["measured mode 7 is unpaired after updating: no analytical mode pairs with it"] == [6]
    assert s["odd"] is None and s["null_reasons"]["odd"][0]["reason"].startswith("not a finite number")


def test_strict_json_of_nested_values():
    text = strict_json({"a": {"b": [1.0, float("-inf"), np.float64("nan")]}, "c": np.array([np.nan, 2.0])},
                       indent=None)
    s = _strict_load(text)
    assert s["a"]["b"] == [1.0, None, None] and s["c"] == [None, 2.0]
    assert s["null_reasons"]["a.b"][0]["entries"] == [1, 2] and s["null_reasons"]["c"][0]["entries"] == [0]


# ------------------------------------------------------------------ the headline error (issue 19 item 6)
def test_headline_leaves_out_a_pairing_artefact(tmp_path, monkeypatch):
    """V.D, flexible modes 1-4: measured mode 4 (489 Hz) paired with the analytical 2683 Hz mode at MAC 0.63
    ("+449 %") was the page's headline. Now it is listed as a weak pair and not counted."""
    quick(monkeypatch)
    res = fake_result(with_optional=False)
    before = res.frequency_error_before.copy()
    before[3], before[4:] = 4.489, [-0.18, -0.035, -0.057, 0.01]
    res.frequency_error_before = before
    mb = np.array(res.mac_before, dtype=float)
    mb[3, 3] = 0.634
    res.mac_before = mb
    res.unpaired_before, res.unpaired_after = [], [7]
    res.frequency_error_after = res.frequency_error_after.copy()
    res.frequency_error_after[7] = np.nan
    out = report(res, tmp_path)
    s = json.loads((out / "summary.json").read_text())
    h = s["headline"]
    assert h["max_frequency_error_before"] == pytest.approx(0.18)
    assert h["weakly_paired_before"] == [{"mode": 4, "error": 4.489, "mac": pytest.approx(0.634)}]
    assert h["counted_before"] == [5, 6, 7, 8] and h["unpaired_after"] == [8]
    page = (out / "index.html").read_text()
    row = page.split("max |frequency error| before</th><td>")[1].split("</td>")[0]
    assert row.startswith("18 % (4 flexible modes paired with MAC &gt;= 0.8)")
    assert "+449 % at MAC 0.63 (weak pair)" in row
    assert "unpaired" in page.split("max |frequency error| after</th><td>")[1].split("</td>")[0]
