"""Kill a run at a random moment, resume it, and compare with a run never stopped, N times over.

    python tests/kill_resume.py [--kills 20] [--seed 0] [--scene plate-impact] [--set key=value ...]

Runs the scene once uninterrupted (``pdjax run ... -o ref.h5 --dump ref.dump``), then, for each trial,
starts the same run as a separate process, sends it SIGINT, SIGTERM or SIGKILL (in turn) at a moment
drawn uniformly over the reference run's wall time (start-up and compilation included; with
``--after-file``, over the time the reference run took from making its file to its end, counted from
the moment the killed run makes its file), and runs
``pdjax run --resume`` on what it left; every third trial the resume is killed too, at a random
moment, and resumed again.  A trial counts as bit for bit when the resumed file's every particle and
observable series and its text dump equal the reference run's exactly; a resume that refuses (exit 2)
counts only if its message says why, and the run is then started afresh.  Prints one line per trial
and the count; exit 1 when any trial ended in a silently different result.

The default scene is the plate-impact plate reduced to a 4 mm radius (985 nodes), 300 steps with a
frame every 20 (the scene tests/test_resume.py kills).
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

REDUCED = ["target.radius=0.004", "clamp.0.radius=0.003", "run.steps=300", "run.output_every=20"]
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
# pdjax as a terminal starts it: SIGINT handled even when this script runs as a background job (which
# ignores SIGINT, and a child inherits that)
_CLI = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from pdjax.cli import main; sys.exit(main(sys.argv[1:]))")


def pdjax(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _CLI, *args, "--no-progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def differences(ref: Path, out: Path) -> list[str]:
    """The series (and the dump) in which ``out`` differs from ``ref``; [] when they are equal bit for bit."""
    bad = []
    with h5py.File(ref, "r") as fa, h5py.File(out, "r", swmr=True) as fb:
        names = []
        fa.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) and
                      name.split("/")[0] in ("particles", "observables") else None)
        for name in names:
            if name not in fb:
                bad.append(f"{name} missing")
                continue
            a, b = fa[name][()], fb[name][()]
            if a.dtype != b.dtype or a.shape != b.shape or not np.array_equal(a, b):
                bad.append(name)
    dump_a, dump_b = ref.with_suffix(".dump"), out.with_suffix(".dump")
    if dump_a.exists() and (not dump_b.exists() or dump_a.read_bytes() != dump_b.read_bytes()):
        bad.append(dump_b.name)
    return bad


def kept(out: Path) -> str:
    """What the killed run's file holds: the step of its resume state, or no frame."""
    try:
        with h5py.File(out, "r", swmr=True) as f:
            return f"left step {int(f['resume/latest'][1])}" if "resume" in f else "left a file, no frame"
    except OSError as e:
        return f"left an unreadable file ({str(e)[:40]})"


def killed(args: list[str], after: float, sig: int, made: Path | None = None) -> tuple[int, str]:
    """Run pdjax with ``args``, send ``sig`` ``after`` seconds in (after ``made`` appears, if given:
    the moment that file is made, whatever this machine's speed); (exit status, stderr)."""
    p = pdjax(*args)
    while made is not None and not made.exists() and p.poll() is None:
        time.sleep(0.002)
    try:
        p.wait(after)
    except subprocess.TimeoutExpired:
        p.send_signal(sig)
    _, err = p.communicate()
    return p.returncode, err


def _flags(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


def resumed(out: Path, run_args: list[str], rng: random.Random, wall: float, kill_again: bool) -> tuple[str, str]:
    """Resume ``out`` to the end (killing the first resume at a random moment if ``kill_again``);
    ('ok' | 'refused' | 'failed', what the last pdjax said).  Refused: the run (``run_args``) again."""
    if kill_again:
        killed(["run", "--resume", str(out)], rng.uniform(0.0, wall), signal.SIGKILL)
    r = subprocess.run([sys.executable, "-c", _CLI, "run", "--resume", str(out), "--no-progress"],
                       capture_output=True, text=True)
    last = (r.stderr.strip().splitlines() or r.stdout.strip().splitlines() or [""])[-1]
    if r.returncode == 0:
        return "ok", last
    if r.returncode == 2 and last.startswith("pdjax: error:"):  # it says why: the run starts afresh
        fresh = subprocess.run([sys.executable, "-c", _CLI, *run_args, "--no-progress"], capture_output=True, text=True)
        return ("refused" if fresh.returncode == 0 else "failed"), last
    return "failed", last


def trial(k: int, folder: Path, scene: str, sets: list[str], ref: Path, window: tuple[float, float],
          rng: random.Random) -> str:
    """One kill and its resume: 'resumed' (bit for bit), 'afresh' (the resume said why not, or there was
    no file; the rerun is bit for bit), 'finished' (the run ended before the signal) or 'WRONG'."""
    out = folder / f"kill{k}.h5"
    sig = SIGNALS[k % len(SIGNALS)]
    at = rng.uniform(0.0, window[1] - window[0])
    wall = window[1]
    args = ["run", scene, *_flags(sets), "-o", str(out), "--dump", str(out.with_suffix(".dump"))]
    rc, _ = killed(args, at, sig, out if window[0] > 0 else None)
    # exit 0: the run ended first, or SIGINT came before Python handled it (a background job ignores it)
    where = "ran to its end" if rc == 0 else "left no file" if not out.exists() else kept(out)
    if not out.exists():  # killed before it made its file: nothing to resume, the run starts afresh
        rc = subprocess.run([sys.executable, "-c", _CLI, *args, "--no-progress"], capture_output=True).returncode
        outcome, said = ("ok" if rc == 0 else "failed"), ""
    else:
        outcome, said = resumed(out, args, rng, wall, kill_again=k % 3 == 2)
    diff = differences(ref, out) if outcome != "failed" else ["not finished"]
    same = not diff and outcome in ("ok", "refused")
    verdict = ("WRONG" if not same else "afresh" if outcome == "refused" or where == "left no file"
               else "finished" if rc == 0 else "resumed")
    when = f"{at:5.2f} s" + (" after its file was made" if window[0] > 0 else "")
    result = "bit for bit" if same else "DIFFERENT: " + ", ".join(diff[:4])
    print(f"kill {k + 1:2d}: {signal.Signals(sig).name:7s} at {when}, {where:22s} -> {outcome:7s} {result}"
          + (f"  [{said}]" if outcome == "refused" else ""), flush=True)
    return verdict


def reference(folder: Path, scene: str, sets: list[str]) -> tuple[Path | None, float, float]:
    """The run never stopped, ``folder/ref.h5`` (None if it failed), when it made its file and its wall time (s)."""
    ref = folder / "ref.h5"
    t0 = time.perf_counter()
    p = pdjax("run", scene, *_flags(sets), "-o", str(ref), "--dump", str(ref.with_suffix(".dump")))
    made = None
    while p.poll() is None:
        if made is None and ref.exists():
            made = time.perf_counter() - t0
        time.sleep(0.005)
    wall = time.perf_counter() - t0
    _, err = p.communicate()
    if p.returncode != 0:
        print(err[-2000:], file=sys.stderr)
        return None, 0.0, wall
    return ref, made or 0.0, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=None, help="scene overrides (default: the reduced plate)")
    ap.add_argument("--after-file", action="store_true", help="kill only after the moment the reference run "
                    "made its file (compilation and the frames), not during the imports and set-up before it")
    a = ap.parse_args(argv)
    sets = a.set if a.set is not None else REDUCED
    rng = random.Random(a.seed)
    with tempfile.TemporaryDirectory(prefix="pdjax-kill-") as tmp:
        folder = Path(tmp)
        ref, made, wall = reference(folder, a.scene, sets)
        if ref is None:
            return 2
        window = (made, wall) if a.after_file else (0.0, wall)
        print(f"reference run: {wall:.1f} s, its file made after {made:.1f} s; each kill at a moment drawn from "
              + (f"the {wall - window[0]:.1f} s after the run made its file" if a.after_file else f"0-{wall:.1f} s"),
              flush=True)
        verdicts = [trial(k, folder, a.scene, sets, ref, window, rng) for k in range(a.kills)]
    n = {v: verdicts.count(v) for v in ("resumed", "afresh", "finished", "WRONG")}
    print(f"{n['resumed']} of {a.kills} kills resumed bit for bit to the final frame of a run never stopped; "
          f"{n['afresh']} left no file to resume or said why not and ran afresh (bit for bit too); "
          f"{n['finished']} ran to their end (the signal too late, or too early for Python); {n['WRONG']} wrong")
    return 0 if n["WRONG"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
