"""Library errors become the documented exceptions, with the command line's messages;
bad arrays are refused with a message naming the argument."""
import numpy as np
import pytest

import btfgpu
from conftest import radians, random_btf


def cli_message(r):
    assert r.returncode == 1, r.stderr
    line = [l for l in r.stderr.splitlines() if l.startswith("btfgpu: ")][-1]
    return line[len("btfgpu: "):]


def test_a_missing_file_is_an_oserror_with_the_path(tmp_path, cli):
    missing = tmp_path / "missing.btf"
    with pytest.raises(OSError) as e:
        btfgpu.Btf.open(missing)
    assert isinstance(e.value, btfgpu.FileError) and isinstance(e.value, btfgpu.Error)
    assert e.value.filename == str(missing)
    assert e.value.errno == 2
    assert str(e.value).startswith(str(missing) + ": ")
    with pytest.raises(btfgpu.FileError, match="missing.basis"):
        btfgpu.Basis.open(tmp_path / "missing.basis")
    with pytest.raises(btfgpu.FileError, match="manifest.json"):
        btfgpu.Capture.open(tmp_path)


def test_a_corrupt_btf_has_the_clis_message(tmp_path, cli):
    good = tmp_path / "good.btf"
    views = radians([[0, 0], [40, 0], [40, 180]])
    random_btf(views, views, 4, 3).write(good)
    bad = tmp_path / "bad.btf"
    bad.write_bytes(good.read_bytes()[:200])
    with pytest.raises(btfgpu.Error) as e:
        btfgpu.Btf.open(bad)
    assert not isinstance(e.value, OSError)
    assert "truncated" in str(e.value)
    # `btfgpu eval` reads the candidate first, with no context of its own.
    r = cli("eval", "--reference", good, bad, ok=False)
    assert cli_message(r) == str(e.value)
    with pytest.raises(btfgpu.Error) as e2:
        btfgpu.evaluate(good, bad)
    assert str(e2.value) == str(e.value)
    notdfmf = tmp_path / "x.btf"
    notdfmf.write_bytes(b"hello world, not a DFMF")
    with pytest.raises(btfgpu.Error, match="not a DFMF file"):
        btfgpu.Btf.open(notdfmf)


def test_a_bad_manifest_has_the_clis_message(tmp_path, cli, basis_path):
    cap = tmp_path / "cap"
    cap.mkdir()
    (cap / "manifest.json").write_text('{"format": "btfgpu-capture", "version": 2}')
    with pytest.raises(btfgpu.Error) as e:
        btfgpu.Capture.open(cap)
    assert "invalid manifest" in str(e.value)
    r = cli("fit-ward", "--capture", cap, "--out", tmp_path / "fit", ok=False)
    assert cli_message(r) == str(e.value)


def test_bad_arguments_are_value_errors(basis_path, capture_path):
    basis = btfgpu.Basis.open(basis_path)
    cap = btfgpu.Capture.open(capture_path)
    for kwargs, needle in [
        (dict(lam="often"), "lam"),
        (dict(lam=-1.0), "lam: lambda must be finite and >= 0"),
        (dict(lam=(1.0, float("nan"))), "lam"),
        (dict(sampling="cubic"), "sampling"),
        (dict(backend="tpu"), "backend"),
        (dict(precision="f64"), "precision"),
        (dict(weights="heavy"), "weights"),
        (dict(prior="flat"), "prior"),
        (dict(anchor=1.0), "anchor"),
        (dict(free_normals=1.5), "free_normals"),
        (dict(free_normals=-0.5), "free_normals"),
    ]:
        with pytest.raises(ValueError, match=needle):
            btfgpu.reconstruct(basis, cap, **kwargs)
    with pytest.raises(ValueError, match="rank"):
        btfgpu.Basis.learn(["a.btf"], rank=0)
    with pytest.raises(ValueError, match="model"):
        btfgpu.fit_ward(cap, model="phong")
    with pytest.raises(ValueError, match="klass"):
        btfgpu.synth("wood", "x")
    with pytest.raises(ValueError, match="device 'tac9'"):
        btfgpu.simulate("m.json", "tac9", "x")


def good_arrays(n=3, h=4, w=5):
    rng = np.random.default_rng(0)
    images = [rng.random((h, w, 3), dtype=np.float32) for _ in range(n)]
    views = np.radians(np.array([[0, 0], [30, 10], [60, 200]], dtype=np.float64))[:n]
    lights = np.radians(np.array([[45, 90], [20, 0], [70, 30]], dtype=np.float64))[:n]
    return images, views, lights


def test_from_arrays_refuses_bad_arrays():
    images, views, lights = good_arrays()
    ok = btfgpu.Capture.from_arrays(images, views, lights)
    assert ok.kinds == ["rgb"] * 3
    cases = [
        (dict(images=[images[0], images[1].astype(np.float64), images[2]]),
         r"images\[1\]: dtype float64 is not float32"),
        (dict(images=[images[0], images[1], np.asfortranarray(images[2])]),
         r"images\[2\]: the array is not C-contiguous"),
        (dict(images=[images[0], images[1][:, :, :2].copy(), images[2]]),
         r"images\[1\]: shape \[4, 5, 2\]"),
        (dict(images=[images[0], images[1][:3].copy(), images[2]]),
         r"images\[1\]: 5x3 pixels, images\[0\] is 5x4"),
        (dict(views=views[:2]), "views: 2 directions for 3 images"),
        (dict(lights=np.radians([[45, 90], [20, 0], [100, 30]])),
         r"lights\[2\].*not in the upper hemisphere"),
        (dict(kinds=["rgb", "mono", "rgb"]), r"images\[1\]: 3 channels, a mono image has 1"),
        (dict(kinds=["rgb", "rgb", "gray"]), r"kinds\[2\]"),
        (dict(masks=[None, np.ones((4, 4), bool), None]), r"masks\[1\]: shape \[4, 4\]"),
        (dict(masks=[None, np.ones((4, 5), np.uint8), None]), r"masks\[1\]: expected a numpy bool"),
    ]
    for change, needle in cases:
        args = dict(images=images, views=views, lights=lights)
        args.update(change)
        with pytest.raises(ValueError, match=needle):
            btfgpu.Capture.from_arrays(**args)
    nan = [im.copy() for im in images]
    nan[2][1, 3, 2] = np.nan
    with pytest.raises(ValueError, match=r"images\[2\]: pixel \(x 3, y 1\) channel 2 is not finite"):
        btfgpu.Capture.from_arrays(nan, views, lights)
    # NaN is allowed where the mask marks the pixel invalid.
    mask = np.ones((4, 5), bool)
    mask[1, 3] = False
    cap = btfgpu.Capture.from_arrays(nan, views, lights, masks=[None, None, mask])
    img, m = cap.image(2)
    assert m is not None and not m[1, 3] and m.sum() == 19
    with pytest.raises(TypeError):
        btfgpu.Capture.from_arrays([[1.0, 2.0]], views[:1], lights[:1])
    mono = [im[:, :, 0].copy() for im in images]
    assert btfgpu.Capture.from_arrays(mono, views, lights).kinds == ["mono"] * 3
