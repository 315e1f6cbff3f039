"""fit_ward's maps, evaluate's metrics (the CLI's `eval --json`), synth and simulate,
Basis.learn/open/save."""
import json

import numpy as np
import pytest

import btfgpu


def test_basis_learn_save_open(tmp_path, klass, basis_path):
    folder, summary = klass
    assert len(summary["materials"]) == 3 and summary["components"] == 8
    b = btfgpu.Basis.open(basis_path)
    assert b.ranks == [6, 4, 4]
    assert b.rows == 81 * 81
    assert b.views.shape == (81, 2) and b.lights.shape == (81, 2)
    assert len(b.materials) == 2
    u = b.u("Y")
    assert u.shape == (6561, 6) and u.dtype == np.float32
    # U * Sigma: orthogonal columns of norms sigma.
    sigma = b.sigma(0)
    assert sigma.shape == (6,)
    gram = u.T.astype(np.float64) @ u / np.outer(sigma, sigma)
    np.testing.assert_allclose(gram, np.eye(6), atol=1e-4)
    p = tmp_path / "again.basis"
    b.save(p)
    np.testing.assert_array_equal(btfgpu.Basis.open(p).u(1), b.u(1))


def test_simulated_capture(capture_path):
    cap = btfgpu.Capture.open(capture_path)
    assert len(cap) > 10 and (cap.width, cap.height) == (24, 16)
    img, mask = cap.image(0)
    assert img.shape[:2] == (16, 24) and mask is None


def test_fit_ward_maps(capture_path):
    cap = btfgpu.Capture.open(capture_path)
    seen = []
    fit = btfgpu.fit_ward(cap, model="ward", progress=lambda d, n: seen.append(d))
    assert fit["diffuse"].shape == (16, 24, 3) and fit["diffuse"].dtype == np.float32
    assert fit["normal"].shape == (16, 24, 3)
    for k in ["specular", "alpha", "rms"]:
        assert fit[k].shape == (16, 24)
    np.testing.assert_allclose(np.linalg.norm(fit["normal"], axis=-1), 1.0, atol=1e-4)
    assert fit["model"] == "ward" and fit["empty_texels"] == 0
    assert seen


def test_evaluate_equals_the_cli(tmp_path, klass, basis_path, capture_path, cli):
    folder, summary = klass
    truth = folder / f"{summary['materials'][0]}.btf"
    btf, _ = btfgpu.reconstruct(btfgpu.Basis.open(basis_path), btfgpu.Capture.open(capture_path),
                                lam=(100.0, 10.0), backend="cpu")
    cand = tmp_path / "cand.btf"
    btf.write(cand)
    ours = btfgpu.evaluate(truth, cand, pairs=20, seed=4)
    theirs = json.loads(cli("eval", "--reference", truth, cand, "--pairs", "20", "--seed", "4", "--json").stdout)
    assert ours == theirs
    # A Btf object in place of a path.
    again = btfgpu.evaluate(truth, btf, pairs=20, seed=4)
    assert again["image"] == ours["image"]
    assert ours["factor"] is not None


def test_residual_basis_learn_and_reconstruct(tmp_path, klass, basis_path, capture_path):
    folder, summary = klass
    paths = [folder / f"{m}.btf" for m in summary["materials"]]
    seen = []
    # A color rank beyond what the residuals hold is capped, with a warning per channel
    # (as `Basis.learn` and `btfgpu basis` warn).
    with pytest.warns(UserWarning, match="rank 100000 requested") as caught:
        b = btfgpu.Basis.learn_residual(paths[1:], rank=(6, 100000), device="tac7-45",
                                        photons=0, seed=4,
                                        progress=lambda d, n: seen.append((d, n)))
    capped = sorted(str(w.message).split(":")[0] for w in caught)
    assert capped == ["channel U", "channel V"], capped
    assert b.ranks[0] == 6 and b.ranks[1] < 100000
    assert seen and seen[-1][0] == seen[-1][1] == 2
    r = b.residual
    assert r == {"carrier": "ward-lobe", "radius": 2, "device": "tac7-45",
                 "photons": 0.0, "seed": 4, "components": 64}
    assert btfgpu.Basis.open(basis_path).residual is None
    p = tmp_path / "res.basis"
    b.save(p)
    back = btfgpu.Basis.open(p)
    assert back.residual == r and back.materials == b.materials
    # The carrier prior by default: the written BTF carries the carrier's components
    # beyond the residual basis's rank.
    btf, report = btfgpu.reconstruct(back, btfgpu.Capture.open(capture_path), lam=(10.0, 10.0),
                                   backend="cpu")
    assert report["sampling"]["prior"] == "carrier"
    u, _ = btf.factors("Y")
    assert u.shape[1] > back.ranks[0]
    # Without the free normals mixed in toward the normal the factors differ.
    btf0, _ = btfgpu.reconstruct(back, btfgpu.Capture.open(capture_path), lam=(10.0, 10.0),
                                 backend="cpu", free_normals=0.0)
    u0, _ = btf0.factors("Y")
    assert u0.shape == u.shape and not np.array_equal(u0, u)
    # An unknown carrier is refused before any work.
    try:
        btfgpu.Basis.learn_residual(paths[1:], rank=4, carrier="phong")
    except ValueError as e:
        assert "phong" in str(e) and "ward-refined" in str(e)
    else:
        raise AssertionError("an unknown carrier was accepted")
