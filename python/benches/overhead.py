"""The overhead of a reconstruction called from Python against the command line's, on a
256 x 256 capture (issue 21: within 5%). Measured, not asserted.

    python python/benches/overhead.py --cli target/release/btfgpu [--size 256] [--runs 3]

Makes a synthetic leather class (UBO2003 directions) at the size, its basis from two
materials and a TAC7 capture of a third, then times, alternating, `btfgpu reconstruct`
(wall time of the process: reading the basis and capture, the solve, writing the .btf
and its sidecar) and the same work from Python (Basis.open, Capture.open, reconstruct,
Btf.write), both on the CPU backend with the automatic lambda and with a given one.
Prints one JSON object: seconds per run, medians, and Python / CLI.
"""
import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import btfgpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cli", required=True)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--work")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    work = Path(args.work or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    n = args.size
    if not (work / "class").exists():
        btfgpu.synth("leather", work / "class", count=3, size=(n, n), directions="ubo2003",
                     components=16, seed=5)
    names = sorted(p.stem for p in (work / "class").glob("*.btf"))
    if not (work / "b.basis").exists():
        btfgpu.Basis.learn([work / "class" / f"{m}.btf" for m in names[1:]],
                           rank=(16, 8)).save(work / "b.basis")
    if not (work / "scan").exists():
        btfgpu.simulate(work / "class" / f"{names[0]}.json", "tac7-45", work / "scan",
                        photons=4000.0)
    out = {"size": n, "backend": args.backend, "runs": args.runs}
    for lam, flag in [("auto", "auto"), ((150.0, 8.0), "150,8")]:
        cli_s, py_s = [], []
        for r in range(args.runs):
            target = work / f"cli-{r}.btf"
            for p in (target, Path(str(target) + ".json")):
                p.unlink(missing_ok=True)
            t = time.perf_counter()
            subprocess.run([args.cli, "reconstruct", "--basis", str(work / "b.basis"),
                            "--capture", str(work / "scan"), "--out", str(target),
                            "--backend", args.backend, "--lambda", flag],
                           check=True, capture_output=True)
            cli_s.append(time.perf_counter() - t)
            target = work / f"py-{r}.btf"
            target.unlink(missing_ok=True)
            t = time.perf_counter()
            basis = btfgpu.Basis.open(work / "b.basis")
            capture = btfgpu.Capture.open(work / "scan")
            btf, report = btfgpu.reconstruct(basis, capture, lam=lam, backend=args.backend)
            btf.write(target)
            py_s.append(time.perf_counter() - t)
        same = (work / "py-0.btf").read_bytes() == (work / "cli-0.btf").read_bytes()
        key = "auto" if lam == "auto" else "given"
        out[key] = {
            "cli_s": cli_s,
            "python_s": py_s,
            "cli_median_s": statistics.median(cli_s),
            "python_median_s": statistics.median(py_s),
            "python_over_cli": statistics.median(py_s) / statistics.median(cli_s),
            "same_file": same,
            "python_stage_s": report["seconds"],
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
