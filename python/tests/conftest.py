"""Fixtures of the Python package's tests: a small synthetic class (three leathers on
a coarse direction set), its basis, and a simulated sparse capture, made once per run
through the package itself."""
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import btfgpu  # the package must import: no test is skipped when it cannot

# A coarse hemisphere: the zenith and rings at 30, 55 and 75 degrees (16 directions).
RINGS = [(0.0, 1), (30.0, 5), (55.0, 5), (75.0, 5)]


def direction_pairs():
    out = []
    for theta, n in RINGS:
        for i in range(n):
            out.append([theta, 360.0 * i / n])
    return out


@pytest.fixture(scope="session")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("btfgpu")


@pytest.fixture(scope="session")
def directions_file(work):
    p = work / "dirs.json"
    p.write_text(json.dumps(direction_pairs()))
    return p


@pytest.fixture(scope="session")
def klass(work, directions_file):
    out = work / "class"
    summary = btfgpu.synth("leather", out, count=3, size=(24, 16),
                           directions="ubo2003", components=8, seed=3)
    return out, summary


@pytest.fixture(scope="session")
def basis_path(work, klass):
    folder, summary = klass
    paths = [folder / f"{m}.btf" for m in summary["materials"]]
    basis = btfgpu.Basis.learn(paths[1:], rank=(6, 4))
    p = work / "class.basis"
    basis.save(p)
    return p


@pytest.fixture(scope="session")
def capture_path(work, klass):
    folder, summary = klass
    material = folder / f"{summary['materials'][0]}.json"
    return Path(btfgpu.simulate(material, "tac7-45", work / "capture"))


@pytest.fixture(scope="session")
def cli():
    """The btfgpu command line (python/test.sh sets BTFGPU_CLI; else the root's debug
    build, else PATH)."""
    exe = os.environ.get("BTFGPU_CLI")
    if not exe:
        root = Path(__file__).resolve().parents[2]
        cand = root / "target" / "debug" / "btfgpu"
        exe = str(cand) if cand.is_file() else shutil.which("btfgpu")
    assert exe and Path(exe).is_file(), "the btfgpu command line is needed (set BTFGPU_CLI)"

    def run(*args, ok=True):
        r = subprocess.run([exe, *map(str, args)], capture_output=True, text=True)
        if ok:
            assert r.returncode == 0, r.stderr
        return r

    return run


def random_btf(views, lights, width, height, components=(5, 3, 3), seed=1,
               precision="f32"):
    """A seeded color model 11 BTF whose decoded RGB lies mostly inside (0, 1)."""
    rng = np.random.default_rng(seed)
    rows, texels = len(views) * len(lights), width * height
    channels = []
    for ch, c in enumerate(components):
        u = rng.random((rows, c), dtype=np.float32) - 0.5
        u[:, 0] = 1.0
        sxv = (rng.random((texels, c), dtype=np.float32) - 0.5) * (
            0.6 / (1.0 + np.arange(c, dtype=np.float32)))
        base = np.log(0.25) if ch == 0 else 0.0
        sxv[:, 0] = base + 0.3 * (rng.random(texels, dtype=np.float32) - 0.5)
        channels.append((np.ascontiguousarray(u), np.ascontiguousarray(sxv)))
    return btfgpu.Btf.from_factors(views, lights, width, height, channels,
                                   precision=precision)


def radians(pairs):
    return np.radians(np.asarray(pairs, dtype=np.float64))
