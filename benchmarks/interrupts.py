"""Scripted interrupts of ``skfem-update run``: every report folder afterwards is one complete report.

Scenarios (each a real ``skfem-update run`` subprocess on the shipped truss case):

* ``first run, SIGINT``: a run into a new folder interrupted while the report is drawn -> no folder;
* ``re-run, SIGINT at <point>``: run A (8 modes) completes, then run B (6 modes) into the same
  folder is interrupted at 5 points (during the update, after map_E.png, mac.png, summary.json
  and index.html appeared in B's staging folder) -> A's complete report (or B's, if the signal
  came after the exchange);
* ``two runs 2.5 s apart`` / ``two runs at once``: the second is refused (exit 2) while the first
  completes -> the first run's report;
* ``killed run, stale lock``: a run killed with SIGKILL leaves its lock file (and staging
  folder); the next run takes the lock over and cleans up -> its complete report;
* ``full disk``: a small tmpfs (``mount -t tmpfs -o size=2m``) holding run A's report, filled so
  that B's report does not fit, at several amounts of free space -> A's report, exit 1 with one
  line; a first run into the full tmpfs -> no folder. Without permission to mount, the disk is
  simulated by a wrapper that makes every write past a byte budget fail with ENOSPC (said in the
  output).

Each folder is read back with :func:`skfem_update.reporting.outdir.verify_report`: the manifest,
summary.json, index.html and every PNG (text chunk) must carry one run id, every file its
recorded size; the number of modes in summary.json tells A (8) from B (6). Nothing is left beside
the folder (lock files, staging folders).

Run: ``python benchmarks/interrupts.py [--mount /mnt/x]`` (about 5-10 minutes on 2 cores; prints
one line per scenario and exits 1 if any folder is not a complete report of one run).
"""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skfem_update.reporting.outdir import verify_report

CASE = (ROOT / "examples" / "case_truss.toml").read_text()
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "VTK_DEFAULT_OPENGL_WINDOW": os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")}

#: Makes every write of the report past SKFEM_UPDATE_WRITE_BUDGET bytes fail with ENOSPC (no mount).
_SIMULATED_DISK = """
import errno, os, sys
from skfem_update.reporting import outdir
import PIL.Image
budget = [int(os.environ["SKFEM_UPDATE_WRITE_BUDGET"])]
def spend(n):
    budget[0] -= n
    if budget[0] < 0:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
real_write = outdir._write_bytes
outdir._write_bytes = lambda path, data: (spend(len(data)), real_write(path, data))[1]
real_save = PIL.Image.Image.save
def save(self, fp, *a, **k):
    real_save(self, fp, *a, **k)
    spend(os.path.getsize(fp) if isinstance(fp, (str, os.PathLike)) else 0)
PIL.Image.Image.save = save
from skfem_update.cli import main
sys.exit(main(sys.argv[1:]))
"""


def cases(work: Path):
    """Case A (the shipped case: 8 modes) and case B (its first 6 modes), with absolute paths."""
    text = CASE.replace('"../meshes/', f'"{(ROOT / "meshes").as_posix()}/').replace(
        '"case_truss_data.csv"', f'"{(ROOT / "examples" / "case_truss_data.csv").as_posix()}"')
    a, b = work / "A.toml", work / "B.toml"
    a.write_text(text)
    b.write_text(text.replace("[update]", "modes = [0, 1, 2, 3, 4, 5]\n\n[update]").replace(
        'title = "Damaged truss (case file example)"', 'title = "B: six modes"'))
    return a, b


def start(case, out, simulated_budget=None):
    cmd = [sys.executable, "-m", "skfem_update.cli", "run", str(case), "--out", str(out), "--quiet"]
    env = dict(ENV)
    if simulated_budget is not None:
        cmd = [sys.executable, "-c", _SIMULATED_DISK, "run", str(case), "--out", str(out), "--quiet"]
        env["SKFEM_UPDATE_WRITE_BUDGET"] = str(simulated_budget)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def finish(proc, timeout=600):
    _out, err = proc.communicate(timeout=timeout)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    return proc.returncode, lines


def staged(out: Path):
    """The staging folders of ``out`` (beside it)."""
    return list(out.parent.glob(f".{out.name}.skfem-update-tmp-*"))


def wait_for(pred, proc, timeout=300.0, poll=0.003):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    return False


def folder_state(out: Path) -> dict:
    """What the folder holds: 'none', 'A', 'B' or 'BROKEN (...)', and leftovers beside it."""
    rep = verify_report(out)
    left = [p.name for p in out.parent.glob(f".{out.name}.skfem-update*")]
    if not out.exists():
        holds = "none"
    elif not rep["complete"]:
        holds = "BROKEN (" + "; ".join(rep["problems"][:3]) + ")"
    else:
        n = len(rep["summary"].get("measured_frequencies_hz", []))
        holds = {8: "A", 6: "B"}.get(n, f"? ({n} modes)")
    return {"holds": holds, "run": rep["run_id"], "leftovers": left}


ROWS = []


def record(name, code, lines, state, allowed, want_code):
    ok = state["holds"] in allowed and not state["leftovers"] and code in want_code and len(lines) <= 1
    line = lines[0] if lines else ""
    ROWS.append(ok)
    print(f"{'ok ' if ok else 'BAD'} | {name:38s} | exit {code:>3} | holds {state['holds']:4s} "
          f"(run {state['run']}) | leftovers {state['leftovers'] or 'none'} | {line[:150]}", flush=True)


def run_a(a, out):
    code, lines = finish(start(a, out))
    assert code == 0, lines
    return folder_state(out)["run"]


def interrupt_points(a, b, work):
    out = work / "int" / "o"
    out.parent.mkdir()
    p = start(a, out)
    hit = wait_for(lambda: any((d / "map_E.png").exists() for d in staged(out)), p)
    p.send_signal(signal.SIGINT)
    code, lines = finish(p)
    record("first run, SIGINT after map_E.png" + ("" if hit else " (missed)"), code, lines, folder_state(out),
           {"none"}, {130})
    run_a(a, out)
    lock = out.parent / f".{out.name}.skfem-update.lock"
    points = [("during the update", lambda: lock.exists(), 0.5)]
    points += [(f"after {f}", (lambda f=f: any((d / f).exists() for d in staged(out))), 0.0)
               for f in ("map_E.png", "mac.png", "summary.json", "index.html")]
    for name, pred, delay in points:
        p = start(b, out)
        hit = wait_for(pred, p)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        code, lines = finish(p)
        record(f"re-run, SIGINT {name}" + ("" if hit else " (missed)"), code, lines, folder_state(out),
               {"A", "B"}, {130, 0})


def concurrent(a, b, work):
    for gap in (2.5, 0.0):
        out = work / f"conc{gap}" / "o"
        out.parent.mkdir()
        first = start(a, out)
        time.sleep(gap)
        second = start(b, out)
        c2, l2 = finish(second)
        c1, l1 = finish(first)
        st = folder_state(out)
        winner = "A" if c1 == 0 else "B"
        name = f"two runs {gap} s apart" if gap else "two runs at once"
        record(f"{name}: first (exit {c1})", c1, l1, st, {winner}, {0, 2})
        record(f"{name}: second (exit {c2})", c2, l2, st, {winner}, {0, 2})
        if sorted([c1, c2]) != [0, 2]:
            ROWS.append(False)
            print("BAD | exactly one of the two runs must be refused", flush=True)


def stale_lock(a, b, work):
    out = work / "stale" / "o"
    out.parent.mkdir()
    run_a(a, out)
    p = start(b, out)
    wait_for(lambda: any((d / "map_E.png").exists() for d in staged(out)), p)
    p.send_signal(signal.SIGKILL)
    p.wait()
    before = folder_state(out)
    record("killed run (SIGKILL): what it left", 0, [], {**before, "leftovers": []}, {"A"}, {0})
    print(f"    left beside the folder: {before['leftovers']}", flush=True)
    p = start(b, out)
    code, lines = finish(p)
    record("next run takes the stale lock over", code, [ln for ln in lines if "took over" not in ln],
           folder_state(out), {"B"}, {0})
    print(f"    its message: {lines[0] if lines else ''}", flush=True)


def full_disk(a, b, work, mount):
    mounted = False
    if mount is not None:
        mnt = Path(mount)
        mnt.mkdir(parents=True, exist_ok=True)
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True, text=True,
                           check=False)
        mounted = r.returncode == 0
        if not mounted:
            print(f"    mount not permitted ({r.stderr.strip()}): the full disk is simulated (ENOSPC past a "
                  "byte budget)", flush=True)
    try:
        base = mnt if mounted else work / "disk"
        base.mkdir(exist_ok=True)
        out = base / "o"
        size_a = _report_bytes(a, work)
        for spare_kb in (20, 150, 300, 500):
            for p in base.iterdir():
                _remove(p)
            budget = None
            if mounted:
                run_a(a, out)
                _fill(base, spare_kb * 1024)
            else:
                run_a(a, out)
                budget = spare_kb * 1024
            code, lines = finish(start(b, out, simulated_budget=budget))
            record(f"full disk, {spare_kb} kB free for B ({'tmpfs' if mounted else 'simulated'})", code, lines,
                   folder_state(out), {"A"}, {1})
        for p in base.iterdir():
            _remove(p)
        if mounted:
            _fill(base, 100 * 1024)
        code, lines = finish(start(a, out, simulated_budget=None if mounted else 100 * 1024))
        record(f"full disk, first run ({'tmpfs' if mounted else 'simulated'})", code, lines, folder_state(out),
               {"none"}, {1})
        print(f"    (a complete report of A takes {size_a / 1024:.0f} kB)", flush=True)
    finally:
        if mounted:
            subprocess.run(["umount", str(mnt)], check=False)


def _report_bytes(a, work) -> int:
    out = work / "size" / "o"
    out.parent.mkdir()
    run_a(a, out)
    return sum(p.stat().st_size for p in out.iterdir())


def _fill(base: Path, spare: int):
    """Fill the file system of ``base`` until ``spare`` bytes are free."""
    st = os.statvfs(base)
    free = st.f_bavail * st.f_frsize
    with open(base / "filler", "wb") as fh:
        fh.write(b"\0" * max(0, free - spare))


def _remove(p: Path):
    import shutil
    if p.is_dir():
        shutil.rmtree(p)
    else:
        p.unlink()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mount", default="/mnt/skfem-update-full", help="where to mount the small tmpfs")
    ap.add_argument("--simulate", action="store_true", help="simulate the full disk (ENOSPC past a byte budget)")
    ap.add_argument("--only", default="interrupts,concurrent,stale,disk")
    args = ap.parse_args()
    r = subprocess.run(["uptime"], capture_output=True, text=True, check=False)
    print(f"load: {r.stdout.strip()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        a, b = cases(work)
        only = set(args.only.split(","))
        if "interrupts" in only:
            interrupt_points(a, b, work)
        if "concurrent" in only:
            concurrent(a, b, work)
        if "stale" in only:
            stale_lock(a, b, work)
        if "disk" in only:
            full_disk(a, b, work, None if args.simulate else args.mount)
    print(f"{sum(ROWS)} of {len(ROWS)} checks ok")
    return 0 if all(ROWS) else 1


if __name__ == "__main__":
    sys.exit(main())
