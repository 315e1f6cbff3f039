"""A .btf written from Python decodes in btf-extractor (the public C++ DFMF reader) to
the images btfgpu decodes."""
import numpy as np
import pytest

import btfgpu
from conftest import radians, random_btf


from btf_extractor import Ubo2014  # noqa: E402  (python/test.sh installs it)


# The C++ reader needs as many views as lights.
SET = radians([[0, 0], [15, 30], [30, 0], [30, 90], [30, 180], [30, 270], [50, 45],
               [50, 135], [50, 225], [50, 315], [70, 0], [70, 120], [70, 240]])


@pytest.mark.parametrize("precision", ["f16", "f32"])
def test_btf_extractor_decodes_what_python_writes(tmp_path, precision):
    btf = random_btf(SET, SET, 7, 5, components=(5, 3, 3), seed=7, precision=precision)
    path = tmp_path / f"py-{precision}.btf"
    btf.write(path)
    theirs = Ubo2014(str(path))
    by_index = {v: k for k, v in theirs.angles_vs_index_dict.items()}
    for light, view in [(0, 0), (3, 11), (12, 2), (6, 6), (9, 12)]:
        img = theirs._angleindex_to_image_unsafe(light, view)
        assert img.shape == (5, 7, 3)
        ours = btf.decode(view, light)
        # BGR on their side, clamped to [0, 1].
        np.testing.assert_allclose(img[..., ::-1], np.clip(ours, 0.0, 1.0), atol=1e-3, rtol=0)
        key = by_index[(light, view)]
        lt, _, vt, _ = key
        assert abs(lt - np.degrees(SET[light][0])) < 0.11
        assert abs(vt - np.degrees(SET[view][0])) < 0.11
        img2 = theirs.angles_to_image(*key)
        np.testing.assert_allclose(img2[..., ::-1], np.clip(ours, 0.0, 1.0), atol=1e-3, rtol=0)
