"""Btf: from factors, written, read back, decoded; direction sets and factors."""
import gc

import numpy as np
import pytest

import btfgpu
from conftest import radians, random_btf

VIEWS = radians([[0, 0], [30, 0], [30, 120], [30, 240], [60, 45], [60, 200]])
LIGHTS = radians([[0, 0], [45, 90], [45, 270], [75, 10]])


def test_from_factors_write_open_round_trip(tmp_path):
    btf = random_btf(VIEWS, LIGHTS, 7, 5, precision="f32")
    p = tmp_path / "r.btf"
    btf.write(p)
    back = btfgpu.Btf.open(p)
    assert (back.width, back.height) == (7, 5)
    assert back.channels == ["Y", "U", "V"]
    assert back.components == [5, 3, 3]
    assert back.color_model == 11
    assert back.cosine is False
    assert back.precision == ["f32"] * 3
    np.testing.assert_array_equal(back.views, btf.views)
    assert back.views.shape == (6, 2) and back.views.dtype == np.float64
    np.testing.assert_allclose(back.views, VIEWS, atol=1e-6)
    for c in range(3):
        u, sxv = btf.factors(c)
        u2, sxv2 = back.factors(["Y", "U", "V"][c])
        assert u.dtype == np.float32 and u.flags.c_contiguous
        assert u.shape == (24, btf.components[c]) and sxv.shape == (35, btf.components[c])
        np.testing.assert_array_equal(u, u2)
        np.testing.assert_array_equal(sxv, sxv2)
    img = back.decode(2, 3)
    assert img.shape == (5, 7, 3) and img.dtype == np.float32
    np.testing.assert_array_equal(img, btf.decode(2, 3))


def test_decode_is_the_factor_product():
    btf = random_btf(VIEWS, LIGHTS, 4, 3, precision="f32")
    v, l = 4, 1
    row = v * len(LIGHTS) + l
    enc = np.stack([btf.factors(c)[1].astype(np.float64) @ btf.factors(c)[0][row].astype(np.float64)
                    for c in range(3)], axis=-1)
    # Color model 11 (docs/color-model.md): channel 0 is log(Y + eps), 1 and 2 are (U - eps)/Y and
    # (V - eps)/Y; then the readers' YUV -> RGB matrix.
    assert np.all(np.isfinite(enc))
    eps = 1e-5
    y = np.exp(enc[..., 0]) - eps
    u = enc[..., 1] * y + eps
    w = enc[..., 2] * y + eps
    rgb = np.stack([y + 1.13983 * w, y - 0.39465 * u - 0.5806 * w, y + 2.03211 * u], axis=-1)
    img = btf.decode(v, l)
    assert img.shape == (btf.height, btf.width, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img.reshape(-1, 3), rgb, rtol=1e-5, atol=1e-6)


def test_decode_at_stored_directions_equals_decode():
    btf = random_btf(VIEWS, LIGHTS, 4, 3)
    for v, l in [(0, 0), (3, 2), (5, 3)]:
        ref = btf.decode(v, l)
        np.testing.assert_array_equal(btf.decode_at(tuple(VIEWS[v]), tuple(LIGHTS[l])), ref)
        np.testing.assert_array_equal(
            btf.decode_at(tuple(VIEWS[v] + 1e-4), tuple(LIGHTS[l]), interpolate=False), ref)


def test_arrays_outlive_the_btf():
    btf = random_btf(VIEWS, LIGHTS, 4, 3)
    img = btf.decode(1, 1)
    u, sxv = btf.factors(0)
    views = btf.views
    keep = (img.copy(), u.copy(), sxv.copy(), views.copy())
    del btf
    gc.collect()
    for a, b in zip((img, u, sxv, views), keep):
        np.testing.assert_array_equal(a, b)


def test_from_factors_refuses_bad_arrays():
    btf = random_btf(VIEWS, LIGHTS, 4, 3)
    chans = [btf.factors(c) for c in range(3)]
    with pytest.raises(ValueError, match=r"channels\[0\]\[0\] \(U\): dtype float64"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3,
                                [(chans[0][0].astype(np.float64), chans[0][1])] + chans[1:])
    with pytest.raises(ValueError, match=r"channels\[1\]\[1\] \(SxV\): the array is not C-contiguous"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3,
                                [chans[0], (chans[1][0], np.asfortranarray(chans[1][1]))] + chans[2:])
    bad = chans[2][1].copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"channels\[2\] \(SxV\): \[3, 1\] is not finite"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3, chans[:2] + [(chans[2][0], bad)])
    with pytest.raises(ValueError, match=r"channels\[0\]\[1\] \(SxV\): shape \[12, 5\], expected \(10, 5\)"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 5, 2, chans)
    with pytest.raises(ValueError, match="3 \\(Y, U, V\\)"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3, chans[:2])
    with pytest.raises(ValueError, match="precision"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3, chans, precision="f8")
    with pytest.raises(TypeError, match="images|numpy float32 array"):
        btfgpu.Btf.from_factors(VIEWS, LIGHTS, 4, 3, [([1.0], [2.0])] * 3)


def test_decode_index_errors_are_value_errors():
    btf = random_btf(VIEWS, LIGHTS, 4, 3)
    with pytest.raises(ValueError, match=r"view index 6 is out of range \(the BTF has 6\)"):
        btf.decode(6, 0)
    with pytest.raises(ValueError, match="upper hemisphere"):
        btf.decode_at((2.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="channel 3 is out of range"):
        btf.factors(3)
