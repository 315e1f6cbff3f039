"""Read a btfgpu basis with safetensors.numpy and print what it holds as one JSON object
(shapes, dtypes, metadata, and a few values) for btfgpu's interop test.

usage: read_basis.py FILE.basis
"""
import json
import sys

from safetensors import safe_open
from safetensors.numpy import load_file


def main():
    path = sys.argv[1]
    tensors = load_file(path)
    with safe_open(path, framework="np") as f:
        meta = f.metadata()
    out = {"metadata": meta, "tensors": {}}
    for name, t in tensors.items():
        out["tensors"][name] = {
            "dtype": str(t.dtype),
            "shape": list(t.shape),
            "first": float(t.flat[0]),
            "last": float(t.flat[-1]),
            "sum": float(t.astype("float64").sum()),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
