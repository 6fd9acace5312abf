"""The compiled backend: CasADi-generated C of the model linearisation plus the dense kernel, built with gcc and
cached in $SHAREDENV_CACHE or ~/.cache/sharedenv, keyed by a hash of the C sources.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sharedenv.config import NmpcConfig, SteeringParams, VehicleParams
from sharedenv.control.nmpc.daqp import _DaqpC
from sharedenv.control.nmpc.kernel import KERNEL_NAME, kernel_source
from sharedenv.control.nmpc.model import NX, P_EY, P_PSI, P_R, P_T, P_VX, P_X, P_Y, _lin_function
from sharedenv.control.nmpc.qp import BOUND_TOL, DAQP_INF, _Layout

__all__ = ["cache_dir"]


def cache_dir() -> Path:
    """Directory of compiled artefacts: $SHAREDENV_CACHE or ~/.cache/sharedenv."""
    env = os.environ.get("SHAREDENV_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sharedenv"


_CFLAGS = ["-O3", "-fPIC", "-shared"]


def _compiled_library(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams,
                      build: bool) -> Path | None:
    """Shared library of the compiled QP build (cached by a hash of its C sources); None if unavailable.

    The sources are CasADi's generated C of the dense ``nmpc_lin`` plus the kernel of
    :mod:`sharedenv.control.nmpc.kernel`. The library is compiled into a temporary file and renamed into place
    (atomic), so concurrent processes never load a partial file.
    """
    lin = _lin_function(cfg, vehicle, steering, dense=True)
    idx = dict(P_X=P_X, P_Y=P_Y, P_PSI=P_PSI, P_VX=P_VX, P_R=P_R, P_EY=P_EY, P_T=P_T)
    kernel = kernel_source(cfg, (lin.sz_arg(), lin.sz_res(), lin.sz_iw(), lin.sz_w()), idx, NX, DAQP_INF,
                           BOUND_TOL)
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("nmpc_lin.c", {"with_header": False})
        cg.add(lin)
        cg.generate(tmp + os.sep)
        lin_c = Path(tmp) / "nmpc_lin.c"
        kernel_c = Path(tmp) / "nmpc_kernel.c"
        kernel_c.write_text(kernel)
        digest = hashlib.sha256(lin_c.read_bytes() + kernel.encode() + " ".join(_CFLAGS).encode()
                                + str(ca.CasadiMeta.version()).encode()).hexdigest()[:16]
        target = cache_dir() / f"sharedenv_nmpc_{digest}.so"
        if target.exists():
            return target
        if not build or shutil.which("gcc") is None:
            return None
        tmp_so = target.parent / f".{target.name}.{os.getpid()}.tmp"
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(["gcc", *_CFLAGS, "-o", str(tmp_so), str(kernel_c), str(lin_c), "-lm"],
                           check=True, capture_output=True, timeout=600)
            os.replace(tmp_so, target)
        except (OSError, subprocess.SubprocessError):
            tmp_so.unlink(missing_ok=True)
            return None
        return target


class _CKernel:
    """The compiled QP build called through ctypes on preallocated input / output buffers."""

    def __init__(self, lib_path: Path, L: _Layout) -> None:
        self.lib = ctypes.CDLL(str(lib_path))
        self.inp = np.zeros(L.np)
        self.out = np.zeros(L.nout)
        fn = getattr(self.lib, KERNEL_NAME)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = ctypes.c_int
        self._fn = fn
        self._args = (self.inp.ctypes.data, self.out.ctypes.data)

        self.solve = self.lib.sharedenv_nmpc_solve
        self.solve.argtypes = [ctypes.c_void_p]
        self.solve.restype = ctypes.c_int
        self.solve_batch = self.lib.sharedenv_nmpc_solve_batch
        self.solve_batch.argtypes = [ctypes.c_int, ctypes.c_void_p]
        self.solve_batch.restype = None

    def __call__(self) -> int:
        return int(self._fn(*self._args))


_GEMV = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_double,
                         ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64, ctypes.c_double,
                         ctypes.c_void_p, ctypes.c_int64)


@functools.cache
def numpy_dgemv() -> int | None:
    """Address of the ``cblas_dgemv`` behind numpy's ``@`` (numpy's bundled ILP64 OpenBLAS), or None.

    The compiled solve calls it for its two matrix-vector products so that it reproduces the Python path bit
    for bit. It is used only if it does: checked once on random (30, 30) and (330, 30) products in both memory
    orders the solver uses; any other numpy build (another BLAS) keeps the Python path.
    """
    import glob

    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*"))
    for path in libs:
        try:
            fn = ctypes.cast(ctypes.CDLL(path).scipy_cblas_dgemv64_, ctypes.c_void_p).value
        except (OSError, AttributeError):
            continue
        if fn is not None and _matches_numpy(_GEMV(fn)):
            return fn
    return None


def _matches_numpy(gemv: Any) -> bool:
    rng = np.random.default_rng(12345)
    for rows, order, trans in ((30, 101, 111), (330, 102, 111)):
        a = rng.standard_normal(rows * 30)
        x = rng.standard_normal(30)
        y = np.empty(rows)
        mat = a.reshape(rows, 30) if order == 101 else a.reshape(30, rows).T
        gemv(order, trans, rows, 30, 1.0, a.ctypes.data, 30 if order == 101 else rows, x.ctypes.data, 1, 0.0,
             y.ctypes.data, 1)
        if not np.array_equal(y, mat @ x):
            return False
    return True


class _Job(ctypes.Structure):
    """One controller's buffers for the C entries ``sharedenv_nmpc_solve`` / ``_solve_batch`` (the C ``nmpc_job``)."""

    _fields_ = [(name, ctypes.c_void_p) for name in (
        "p", "out", "ubar", "z", "sense", "res", "qp", "settings", "pred", "du", "unew", "gdu", "result", "daqp",
        "gemv")]


class _FusedRti:
    """The whole real-time iteration of one controller as one C call on its preallocated buffers.

    ``result`` after a call: [code, torque, rate, T0, qp_iterations] (code 0 ok, 1 bad input, 2 QP build,
    3 QP solve, 4 first move out of bounds); ``pred`` the predicted trajectory, ``ubar`` (the controller's warm
    start, updated in place on success).
    """

    def __init__(self, kernel: _CKernel, daqp: _DaqpC, ubar: np.ndarray, L: _Layout, gemv: int) -> None:
        self.kernel, self.daqp, self.ubar = kernel, daqp, ubar     # kept referenced: the job points into them
        self.pred = np.zeros((L.N + 1, NX))
        self._scratch = np.zeros(2 * L.N + L.N * NX)
        self.result = np.zeros(5)
        scratch = self._scratch.ctypes.data
        item = self._scratch.itemsize
        self.job = _Job(kernel.inp.ctypes.data, kernel.out.ctypes.data, ubar.ctypes.data, daqp.x.ctypes.data,
                        daqp.sense.ctypes.data, ctypes.addressof(daqp.res), ctypes.addressof(daqp.qp),
                        ctypes.addressof(daqp.settings), self.pred.ctypes.data, scratch, scratch + L.N * item,
                        scratch + 2 * L.N * item, self.result.ctypes.data,
                        ctypes.cast(daqp._fn, ctypes.c_void_p).value, gemv)
        self.address = ctypes.addressof(self.job)
        self._solve = kernel.solve

    def __call__(self) -> int:
        return self._solve(self.address)  # type: ignore[no-any-return]


def solve_batch(jobs: list[_FusedRti]) -> None:
    """Run the jobs (controllers of one compiled library) in one C call, one after another."""
    if jobs:
        arr = (ctypes.c_void_p * len(jobs))(*[j.address for j in jobs])
        jobs[0].kernel.solve_batch(len(jobs), arr)
