"""reconstruct from arrays equals the command line's reconstruct of the same capture on
disk, bitwise; the report; the GIL is released; Ctrl-C interrupts; arrays outlive."""
import _thread
import gc
import threading
import time

import numpy as np
import pytest

import btfgpu


def arrays_of(capture):
    images, masks = [], []
    for i in range(len(capture)):
        img, mask = capture.image(i)
        images.append(img)
        masks.append(mask)
    return images, capture.views, capture.lights, capture.kinds, masks


def test_capture_open_and_from_arrays_agree(capture_path):
    disk = btfgpu.Capture.open(capture_path)
    images, views, lights, kinds, masks = arrays_of(disk)
    mem = btfgpu.Capture.from_arrays(images, views, lights, kinds, masks)
    assert len(mem) == len(disk) and (mem.width, mem.height) == (disk.width, disk.height)
    assert mem.kinds == disk.kinds and mem.folder == "<arrays>"
    np.testing.assert_array_equal(mem.views, disk.views)
    np.testing.assert_array_equal(mem.lights, disk.lights)
    assert set(kinds) <= {"mono", "rgb"}
    img = images[0]
    assert img.dtype == np.float32 and img.ndim == 3 and img.shape[:2] == (disk.height, disk.width)


@pytest.mark.parametrize("lam", ["auto", (150.0, 8.0)])
def test_reconstruct_from_arrays_equals_the_cli_bitwise(tmp_path, basis_path, capture_path, cli, lam):
    disk = btfgpu.Capture.open(capture_path)
    images, views, lights, kinds, masks = arrays_of(disk)
    mem = btfgpu.Capture.from_arrays(images, views, lights, kinds, masks)
    basis = btfgpu.Basis.open(basis_path)
    btf, report = btfgpu.reconstruct(basis, mem, lam=lam, backend="cpu")
    # The same arrays written as a capture folder, reconstructed by the CLI.
    folder = mem.write(tmp_path / "written")
    out = tmp_path / "cli.btf"
    lam_arg = lam if isinstance(lam, str) else f"{lam[0]},{lam[1]}"
    cli("reconstruct", "--basis", basis_path, "--capture", folder, "--out", out,
        "--backend", "cpu", "--lambda", lam_arg)
    theirs = btfgpu.Btf.open(out)
    assert (theirs.width, theirs.height) == (btf.width, btf.height)
    for c in range(3):
        for a, b in zip(btf.factors(c), theirs.factors(c)):
            assert a.tobytes() == b.tobytes()
        assert btf.sigma(c).tobytes() == theirs.sigma(c).tobytes()
    mine = tmp_path / "py.btf"
    btf.write(mine)
    assert mine.read_bytes() == out.read_bytes()
    # The report.
    if lam == "auto":
        choice = report["lambda_choice"]
        assert choice is not None and choice["curves"]
        assert report["lambda"]["luminance"] > 0
    else:
        assert report["lambda"] == {"luminance": 150.0, "color": 8.0}
        assert report["lambda_choice"] is None
    assert report["backend"] == "cpu (faer)"
    assert "solve" in report["seconds"] and "load" in report["seconds"]
    assert report["sampling"]["rule"] == "interpolated"
    assert len(report["flagged"]) == 3


def test_reconstruct_of_the_folder_equals_from_arrays(basis_path, capture_path):
    disk = btfgpu.Capture.open(capture_path)
    mem = btfgpu.Capture.from_arrays(*arrays_of(disk))
    basis = btfgpu.Basis.open(basis_path)
    a, _ = btfgpu.reconstruct(basis, disk, lam=(100.0, 10.0), backend="cpu")
    b, _ = btfgpu.reconstruct(basis, mem, lam=(100.0, 10.0), backend="cpu")
    for c in range(3):
        assert a.factors(c)[1].tobytes() == b.factors(c)[1].tobytes()


def test_confidence_and_progress(basis_path, capture_path):
    cap = btfgpu.Capture.open(capture_path)
    seen = []
    btf, report = btfgpu.reconstruct(btfgpu.Basis.open(basis_path), cap, lam=50.0,
                                     backend="cpu", confidence=True,
                                     progress=lambda d, n: seen.append((d, n)))
    assert seen and seen[-1] == (cap.width * cap.height, cap.width * cap.height)
    conf = report["confidence"]
    assert conf["format"] == "btfgpu-confidence" and len(conf["channels"]) == 3


def test_the_gil_is_released(basis_path, capture_path):
    basis = btfgpu.Basis.open(basis_path)
    cap = btfgpu.Capture.open(capture_path)
    count = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            count[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    try:
        time.sleep(0.05)
        before = count[0]
        t0 = time.perf_counter()
        btfgpu.reconstruct(basis, cap, lam="auto", backend="cpu")
        seconds = time.perf_counter() - t0
        during = count[0] - before
    finally:
        stop.set()
        t.join()
    # With the GIL held for the call, the thread would get a few switch intervals at
    # most (at the progress ticks); released, it counts all along.
    assert seconds > 0.02
    assert during > 20_000 * seconds, (during, seconds)


def test_a_progress_callback_exception_stops_the_call(basis_path, capture_path):
    cap = btfgpu.Capture.open(capture_path)

    class Stop(Exception):
        pass

    def progress(done, total):
        raise Stop(f"{done}/{total}")

    with pytest.raises(Stop):
        btfgpu.reconstruct(btfgpu.Basis.open(basis_path), cap, lam=10.0, backend="cpu",
                           progress=progress)


def test_ctrl_c_interrupts_and_leaves_no_partial_output(tmp_path, directions_file):
    out = tmp_path / "class"
    calls = [0]

    def progress(done, total):
        calls[0] += 1
        if calls[0] == 1:
            _thread.interrupt_main()  # what Ctrl-C does: SIGINT's flag for the main thread

    with pytest.raises(KeyboardInterrupt):
        btfgpu.synth("fabric", out, count=2, size=(32, 32), directions=str(directions_file),
                     components=4, progress=progress)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []


def test_ctrl_c_interrupts_a_reconstruction(basis_path, capture_path):
    cap = btfgpu.Capture.open(capture_path)
    with pytest.raises(KeyboardInterrupt):
        btfgpu.reconstruct(btfgpu.Basis.open(basis_path), cap, lam=10.0, backend="cpu",
                           progress=lambda d, n: _thread.interrupt_main())


def test_arrays_outlive_the_reconstruction(basis_path, capture_path):
    basis = btfgpu.Basis.open(basis_path)
    cap = btfgpu.Capture.from_arrays(*arrays_of(btfgpu.Capture.open(capture_path)))
    btf, report = btfgpu.reconstruct(basis, cap, lam=(80.0, 5.0), backend="cpu")
    img = btf.decode(0, 0)
    u, sxv = btf.factors(0)
    copies = [img.copy(), u.copy(), sxv.copy()]
    del btf, basis, cap, report
    gc.collect()
    for a, b in zip([img, u, sxv], copies):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isfinite(img))


def test_the_gpu_backend_agrees_with_the_cpu(basis_path, capture_path):
    """On whatever Vulkan adapter is present (Mesa lavapipe in CI, which scripts/test.sh
    installs): f32 on the GPU against faer's f64, so close, not bitwise."""
    basis = btfgpu.Basis.open(basis_path)
    cap = btfgpu.Capture.open(capture_path)
    cpu, _ = btfgpu.reconstruct(basis, cap, lam=(100.0, 10.0), backend="cpu", precision="f32")
    gpu, report = btfgpu.reconstruct(basis, cap, lam=(100.0, 10.0), backend="gpu",
                                     precision="f32")
    assert report["backend"] != "cpu (faer)"
    for c in range(3):
        a, b = cpu.factors(c)[1], gpu.factors(c)[1]
        scale = float(np.abs(a).max())
        np.testing.assert_allclose(b, a, atol=2e-3 * scale, rtol=0)
    np.testing.assert_allclose(gpu.decode(3, 5), cpu.decode(3, 5), rtol=1e-2, atol=1e-4)


def test_the_wrappers_defaults_are_the_librarys():
    # The Python wrapper names its defaults; the free-normal share is the library's own
    # constant, not a copy of its value.
    import inspect
    default = inspect.signature(btfgpu.reconstruct).parameters["free_normals"].default
    assert default is btfgpu.DEFAULT_FREE_NORMALS
    assert 0.0 < btfgpu.DEFAULT_FREE_NORMALS <= 1.0
