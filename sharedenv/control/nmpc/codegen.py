"""The compiled backend: CasADi-generated C of the model linearisation plus the dense kernel, built with gcc and
cached in $SHAREDENV_CACHE or ~/.cache/sharedenv, keyed by a hash of the C sources.

The cache is shared state that another user or a corrupted disk could change, so nothing in it is loaded blindly
(threat model in the README's Reliability section). An entry is the library ``sharedenv_nmpc_<key>.so`` and its
manifest ``sharedenv_nmpc_<key>.json`` holding the library's SHA-256 and the SHA-256 of its answer to one fixed
self-test QP. Before ``dlopen`` the folder must be owned by this user and not group/world-writable, both files
must be regular files owned by this user and not group/world-writable, and the library's bytes must match the
recorded digest (a truncated or altered file is rebuilt, never mapped). After loading, the kernel must reproduce
the recorded self-test answer bit for bit. A build compiles in a private temporary folder, checks the kernel's
self-test answer against the uncompiled CasADi QP build (relative error ≤ 1e-9), and only then writes library
and manifest atomically (0644; a created cache folder is 0700).

Fallback: no compiler, a cache folder that cannot be trusted or used (group/world-writable, owned by another
user, a file, read-only or not creatable while the entry is missing) or a self-test failure gives a
``RuntimeWarning`` naming the reason, and the solver uses the ``casadi`` backend (``backend="compiled"`` raises
``ValueError`` instead).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from sharedenv.config import NmpcConfig, SteeringParams, VehicleParams
from sharedenv.control.nmpc.daqp import _DaqpC
from sharedenv.control.nmpc.kernel import INIT_NAME, KERNEL_NAME, kernel_source
from sharedenv.control.nmpc.model import NX, P_EPSI, P_EY, P_PSI, P_R, P_T, P_THETA, P_VX, P_X, P_Y, _lin_function
from sharedenv.control.nmpc.qp import BOUND_TOL, DAQP_INF, _build_qp_function, _Layout
from sharedenv.files import load_json, write_atomic

__all__ = ["cache_dir", "NO_COMPILER"]

NO_COMPILER = "the QP code is not cached and gcc is not available"
"""The reason :func:`load_kernel` gives when there is simply no compiler."""

_CFLAGS = ["-O3", "-ffp-contract=off", "-fPIC", "-shared"]
"""gcc's flags. ``-ffp-contract=off``: a·b + c stays a product and a sum (IEEE rounding of each), never a fused
multiply-add, on every platform (gcc contracts by default where the target has FMA, e.g. aarch64: built for it
without the flag the kernel has hundreds of fused instructions, with it none; tests/control/test_kernel_platforms.py
where a cross compiler is installed). The kernel's other floating-point calls are ``sqrt`` (exact) and ``sincos``
(the C library's: README, Determinism)."""
_SELFTEST_RTOL = 1e-9
"""Largest relative difference of the kernel's self-test answer from the CasADi QP build accepted at build."""


def cache_dir() -> Path:
    """Directory of compiled artefacts: $SHAREDENV_CACHE or ~/.cache/sharedenv."""
    env = os.environ.get("SHAREDENV_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sharedenv"


def _untrusted(st: os.stat_result) -> str | None:
    """Why a file or folder with this status cannot be trusted (another owner, group/world-writable), or None."""
    if st.st_uid != os.getuid():
        return f"is owned by uid {st.st_uid}, not by this user (uid {os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is group/world-writable (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _folder_problem(folder: Path) -> str | None:
    """Why the cache folder cannot be used, or None; a missing folder is created with mode 0700."""
    if not folder.exists():
        try:
            folder.mkdir(mode=0o700, parents=True)
        except FileExistsError:
            pass                                    # created meanwhile by another process: checked below
        except OSError as exc:
            return f"cannot be created ({exc.strerror or exc})"
    try:
        st = folder.stat()
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    return _untrusted(st)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _selftest_input(cfg: NmpcConfig, L: _Layout) -> np.ndarray:
    """The fixed self-test QP: 20 m/s, 0.4 m left of the lane centre, 2 N·m of torque, λ = 4, a gentle curve."""
    p = np.zeros(L.np)
    x0 = np.zeros(NX)
    x0[[P_VX, P_EY, P_EPSI, P_R, P_THETA, P_T]] = 20.0, 0.4, 0.02, 0.05, 0.01, 2.0
    p[L.p_x0] = x0
    p[L.p_u] = 0.5
    p[L.p_lam] = 4.0
    p[L.p_rho] = 0.002
    p[L.p_eyu] = cfg.ey_max
    p[L.p_eyl] = cfg.ey_min
    return p


class _CKernel:
    """The compiled QP build called through ctypes on preallocated input / output buffers (the output's constant
    entries written once, by the library's init entry).

    The library's work arrays are static, shared by every controller of one problem configuration, so it is
    loaded as a :class:`ctypes.PyDLL`: its calls keep the GIL (plain ctypes releases it), so controllers used
    from several Python threads at once solve one after another instead of overwriting each other's work."""

    def __init__(self, lib_path: Path, L: _Layout) -> None:
        self.path = lib_path            # controllers of one library can be solved in one batch call
        self.lib = ctypes.PyDLL(str(lib_path))
        self.inp = np.zeros(L.np)
        self.out = np.zeros(L.nout)
        init = getattr(self.lib, INIT_NAME)
        init.argtypes = [ctypes.c_void_p]
        init.restype = None
        init(self.out.ctypes.data)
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

    def answer(self, p: np.ndarray) -> np.ndarray | None:
        """The kernel's output for the parameter vector ``p`` (None on a failure status)."""
        self.inp[:] = p
        if self() != 0:
            return None
        return self.out.copy()


def _sources(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams, tmp: Path) -> tuple[list[Path], str]:
    """Write the C sources into ``tmp``; return them and the cache key (hash of sources, flags, CasADi)."""
    lin = _lin_function(cfg, vehicle, steering, dense=True)
    idx = dict(P_X=P_X, P_Y=P_Y, P_PSI=P_PSI, P_VX=P_VX, P_R=P_R, P_EY=P_EY, P_T=P_T)
    kernel = kernel_source(cfg, (lin.sz_arg(), lin.sz_res(), lin.sz_iw(), lin.sz_w()), idx, NX, DAQP_INF,
                           BOUND_TOL)
    cg = ca.CodeGenerator("nmpc_lin.c", {"with_header": False})
    cg.add(lin)
    cg.generate(str(tmp) + os.sep)
    lin_c = tmp / "nmpc_lin.c"
    kernel_c = tmp / "nmpc_kernel.c"
    kernel_c.write_text(kernel)
    key = _sha256(lin_c.read_bytes() + kernel.encode() + " ".join(_CFLAGS).encode()
                  + str(ca.CasadiMeta.version()).encode())[:32]
    return [kernel_c, lin_c], key


def _verified_entry(lib: Path, manifest: Path) -> str | None:
    """The recorded self-test digest if the entry's files pass every check before loading, else None."""
    try:
        for f in (lib, manifest):
            st = f.lstat()
            if not stat.S_ISREG(st.st_mode) or _untrusted(st) is not None:
                return None
        record = load_json(manifest)
        data = lib.read_bytes()
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("sha256") != _sha256(data):
        return None
    answer = record.get("selftest_sha256")
    return answer if isinstance(answer, str) else None


def _build(sources: list[Path], tmp: Path, L: _Layout, cfg: NmpcConfig, vehicle: VehicleParams,
           steering: SteeringParams) -> tuple[bytes, str] | str:
    """Compile in ``tmp`` and self-test against the CasADi QP build: (library bytes, answer digest) or a reason."""
    so = tmp / "nmpc.so"
    try:
        subprocess.run(["gcc", *_CFLAGS, "-o", str(so), *map(str, sources), "-lm"],
                       check=True, capture_output=True, timeout=600)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"gcc failed ({type(exc).__name__})"
    p = _selftest_input(cfg, L)
    try:
        got = _CKernel(so, L).answer(p)
    except (OSError, AttributeError) as exc:
        return f"the freshly built kernel cannot be loaded ({exc})"
    want = _build_qp_function(cfg, vehicle, steering)(p).full().ravel()
    if got is None or not np.all(np.abs(got - want) <= _SELFTEST_RTOL * np.maximum(1.0, np.abs(want))):
        return "the freshly built kernel failed its self-test against the casadi QP build"
    return so.read_bytes(), _sha256(got.tobytes())


_KEYS: dict[tuple[NmpcConfig, VehicleParams, SteeringParams], str] = {}
"""The cache key of every problem this process has generated the sources of (:func:`_sources`: ≈ 11 ms of CasADi
code generation, most of an env's construction; the key is a function of the problem alone)."""


def _load_entry(folder: Path, key: str, L: _Layout, cfg: NmpcConfig) -> _CKernel | str | None:
    """The cache entry ``key`` verified, loaded and self-tested (module docstring); a reason if it failed its
    self-test (then removed); None if there is no valid entry (missing or damaged: to be rebuilt)."""
    lib, manifest = folder / f"sharedenv_nmpc_{key}.so", folder / f"sharedenv_nmpc_{key}.json"
    answer = _verified_entry(lib, manifest)
    if answer is None:
        return None
    try:
        kernel = _CKernel(lib, L)
        got = kernel.answer(_selftest_input(cfg, L))
    except (OSError, AttributeError):          # not loadable, or an entry point missing: not our kernel
        got = None
    if got is not None and _sha256(got.tobytes()) == answer:
        return kernel
    for f in (manifest, lib):               # a kernel that fails its self-test is never used again
        f.unlink(missing_ok=True)
    return f"the cached NMPC kernel {lib} failed its self-test (removed; rebuilt on the next start)"


def load_kernel(cfg: NmpcConfig, vehicle: VehicleParams, steering: SteeringParams, build: bool = True
                ) -> _CKernel | str:
    """The verified compiled QP build, or the reason it cannot be had (:data:`NO_COMPILER` or a cache problem).

    A cached entry is checked before loading and self-tested after (module docstring); a missing or invalid
    entry is rebuilt when ``build`` and gcc is available. The sources are generated once per problem and process
    (:data:`_KEYS`); every call checks the folder and the entry again.
    """
    L = _Layout(cfg.N)
    folder = cache_dir()
    problem = _folder_problem(folder)
    if problem is not None:
        return f"the NMPC code cache {folder} {problem}"
    known = _KEYS.get((cfg, vehicle, steering))
    found = _load_entry(folder, known, L, cfg) if known is not None else None
    if found is not None:
        return found
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sources, key = _sources(cfg, vehicle, steering, tmp)
        _KEYS[(cfg, vehicle, steering)] = key
        found = _load_entry(folder, key, L, cfg) if key != known else None
        if found is not None:
            return found
        if not build or shutil.which("gcc") is None:
            return NO_COMPILER
        built = _build(sources, tmp, L, cfg, vehicle, steering)
        if isinstance(built, str):
            return built
        data, answer = built
        lib, manifest = folder / f"sharedenv_nmpc_{key}.so", folder / f"sharedenv_nmpc_{key}.json"
        try:
            write_atomic(lib, data)
            write_atomic(manifest, f'{{"sha256": "{_sha256(data)}", "selftest_sha256": "{answer}"}}\n')
        except OSError as exc:
            return f"the NMPC code cache {folder} is not writable ({exc.strerror or exc})"
    return load_kernel(cfg, vehicle, steering, build=False)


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
        "p", "out", "ubar", "z", "sense", "res", "qp", "settings", "pred", "du", "unew", "gdu", "result", "gemv")]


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
                        scratch + 2 * L.N * item, self.result.ctypes.data, gemv)
        self.address = ctypes.addressof(self.job)
        self.solve = kernel.solve
        """The C entry; ``solve(address)`` is the call (what ``self()`` does, one Python frame less)."""

    def __call__(self) -> int:
        return self.solve(self.address)  # type: ignore[no-any-return]


def solve_batch(jobs: list[_FusedRti]) -> None:
    """Run the jobs (controllers of one compiled library) in one C call, one after another."""
    if jobs:
        arr = (ctypes.c_void_p * len(jobs))(*[j.address for j in jobs])
        jobs[0].kernel.solve_batch(len(jobs), arr)
