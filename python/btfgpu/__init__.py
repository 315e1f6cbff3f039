"""btfgpu from Python: BTFs (bidirectional texture functions) reconstructed from sparse
scanner captures, numpy in and numpy out.

Arrays: images and factors are float32, C order; images ``(height, width, channels)``,
row 0 at the top; directions ``(n, 2)`` float64 ``(theta, phi)`` in radians, in the
sample's frame. Long calls (``reconstruct``, ``fit_ward``, ``Basis.learn``, ``evaluate``,
``synth``, ``simulate``) release the GIL, take an optional ``progress(done, total)``
callback and stop on Ctrl-C with ``KeyboardInterrupt``, leaving no partial output.

Errors: ``ValueError`` for bad arguments (arrays included: the message names the
argument), ``btfgpu.FileError`` (an ``OSError`` whose ``filename`` is the path) for files,
``btfgpu.Error`` otherwise; the messages are the command line's.

    import btfgpu
    basis = btfgpu.Basis.open("leather.basis")
    capture = btfgpu.Capture.open("scan")
    btf, report = btfgpu.reconstruct(basis, capture)
    btf.write("scan.btf")
    image = btf.decode(0, 0)          # (height, width, 3) float32, linear RGB
"""

from ._errors import Error, FileError
from ._btfgpu import (
    Basis,
    Btf,
    Capture,
    DEFAULT_FREE_NORMALS,
    __version__,
    evaluate,
    fit_ward,
    simulate,
    synth,
)
from ._btfgpu import reconstruct as _reconstruct


def reconstruct(basis, capture, lam="auto", sampling="interpolated", backend="auto",
                confidence=False, precision="f16", weights="uniform", prior="auto",
                anchor=0.0, free_normals=DEFAULT_FREE_NORMALS, block_mib=256, progress=None):
    """Reconstructs ``capture`` with the class ``basis`` as ``btfgpu reconstruct`` does
    (the same options, defaults and result, bit for bit on the same backend) and returns
    ``(btf, report)``.

    ``lam``: ``"auto"`` (cross-validated), ``"auto-min"``, ``"auto-1se"``, a number (both weights) or
    ``(luminance, color)``. ``sampling``: ``"interpolated"``, ``"nearest"`` or ``"idw"``.
    ``backend``: ``"auto"`` (a hardware GPU, else the CPU), ``"gpu"`` (any adapter) or
    ``"cpu"`` (faer). ``confidence``: also the confidence map, in the report.
    ``precision``: ``"f16"`` or ``"f32"`` factors. ``weights``: ``"uniform"``,
    ``"luminance"``, ``"luminance2"``. ``prior``: ``"auto"`` (``"carrier"`` for a
    residual basis, ``btfgpu basis --residual``, else ``"zero"``), ``"carrier"``,
    ``"zero"`` or ``"mean"``. ``anchor``:
    the tap anchors' weight in [0, 1). ``free_normals``: with the carrier prior and the
    lobe-refined carrier, the share of the per-texel-normal carrier mixed in below 56
    degrees of view zenith, in [0, 1] (0: none; default ``DEFAULT_FREE_NORMALS``, the
    library's). ``progress(done, total)``: texels solved.

    The report is a dict: ``lambda`` (``luminance``, ``color``), ``lambda_choice`` (the
    automatic choice with its cross-validation ``curves``, or None), ``seconds`` per
    stage, ``backend``, ``notice``, ``warnings``, ``flagged`` texels per channel,
    ``sampling``, ``blocks`` and ``confidence`` (or None). The GIL is released during the
    call; Ctrl-C raises ``KeyboardInterrupt``.
    """
    return _reconstruct(basis, capture, lam=lam, sampling=sampling, backend=backend,
                        confidence=confidence, precision=precision, weights=weights,
                        prior=prior, anchor=anchor, free_normals=free_normals,
                        block_mib=block_mib, progress=progress)


__all__ = [
    "Basis",
    "Btf",
    "Capture",
    "DEFAULT_FREE_NORMALS",
    "Error",
    "FileError",
    "evaluate",
    "fit_ward",
    "reconstruct",
    "simulate",
    "synth",
    "__version__",
]
