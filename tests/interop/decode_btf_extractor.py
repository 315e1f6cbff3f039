"""Decode images of a .btf with btf-extractor 1.7.0 (the C++ reader from zeroeffects/btf),
for btfgpu's interop test.

usage: decode_btf_extractor.py FILE.btf OUT_DIR LIGHT,VIEW [LIGHT,VIEW ...]

For each (light index, view index) pair writes OUT_DIR/L_V.f32 (raw little-endian float32,
height x width x 3, BGR as the reader returns it) from `_angleindex_to_image_unsafe`, and
OUT_DIR/L_V.angles.f32 from `angles_to_image` with the pair's own angle key, and prints
one JSON line per pair with the key (degrees) so the caller can check the directions.
"""
import json
import sys

import numpy as np
from btf_extractor import Ubo2014


def main():
    path, out_dir, pairs = sys.argv[1], sys.argv[2], sys.argv[3:]
    btf = Ubo2014(path)
    by_index = {v: k for k, v in btf.angles_vs_index_dict.items()}
    for pair in pairs:
        light, view = (int(x) for x in pair.split(","))
        img = btf._angleindex_to_image_unsafe(light, view)
        img.astype("<f4").tofile(f"{out_dir}/{light}_{view}.f32")
        key = by_index[(light, view)]
        img2 = btf.angles_to_image(*key)
        img2.astype("<f4").tofile(f"{out_dir}/{light}_{view}.angles.f32")
        print(json.dumps({"light": light, "view": view, "key": list(key),
                          "shape": list(img.shape)}))


if __name__ == "__main__":
    main()
