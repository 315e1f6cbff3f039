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
    __version__,
    evaluate,
    fit_ward,
    reconstruct,
    simulate,
    synth,
)

__all__ = [
    "Basis",
    "Btf",
    "Capture",
    "Error",
    "FileError",
    "evaluate",
    "fit_ward",
    "reconstruct",
    "simulate",
    "synth",
    "__version__",
]
