"""The worked example runs: capture folder and basis in, comparison figure out."""
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "compare_reconstruction.py"


def test_the_example_draws_the_comparison_figure(tmp_path, klass, basis_path, capture_path):
    folder, summary = klass
    reference = folder / f"{summary['materials'][0]}.btf"
    out = tmp_path / "comparison.png"
    r = subprocess.run([sys.executable, str(EXAMPLE), "--basis", str(basis_path),
                        "--capture", str(capture_path), "--reference", str(reference),
                        "--out", str(out), "--backend", "cpu"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in r.stdout
