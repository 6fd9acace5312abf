"""Python glue of one compiled NMPC solve: the whole ``solve()`` vs its one C call, CPU time per call.

    .venv/bin/python benchmarks/bench_nmpc_glue.py [--calls 300] [--repeats 7]

The same corrective problem is solved repeatedly (warm working set, 1-2 DAQP iterations): ``solve()`` (shape
checks, packing, the C entry ``sharedenv_nmpc_solve``, the NmpcSolution), the C entry alone, its QP build alone
(``sharedenv_nmpc_qp_c``; the rest of the C entry is DAQP and the post-processing) and the previous step-by-step
path (QP-build call, DAQP call, numpy post-processing) for comparison; glue = solve - C entry.
Best of ``--repeats`` interleaved blocks of ``--calls`` calls, ``time.process_time`` (other jobs do not count).

Then the QP solver alone: libdaqp.so's ``daqp_quadprog`` (the casadi wheel's DAQP, the uncompiled path) against
the kernel library's transcription (``sharedenv_nmpc_ldp``, :mod:`sharedenv.control.nmpc.ldp`) on the same QPs,
with their mean iteration count: the corrective problem above (cold working set) and 20 evasive QPs whose
general bounds are tightened at random (many active constraints, as in an evasion).
"""

from __future__ import annotations

import argparse
import ctypes
import time

import numpy as np
from calibration import calibration_line

from sharedenv.config import CORRECTIVE_NMPC, EVASIVE_NMPC
from sharedenv.control.nmpc.daqp import _DaqpProblem, _DaqpResult
from sharedenv.control.nmpc.model import NX, P_EY, P_VX
from sharedenv.control.nmpc.solver import SharedSteeringNMPC


def _cpu_us(fns, calls: int, repeats: int) -> list[float]:
    """Best CPU time per call [µs] of each function, measured in interleaved blocks."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.process_time()
            for _ in range(calls):
                fn()
            best[k] = min(best[k], (time.process_time() - t0) / calls)
    return [b * 1e6 for b in best]


def _qp_calls(solver: SharedSteeringNMPC, outs: list[np.ndarray]) -> tuple[list, float]:
    """(one call per solver: libdaqp.so, the kernel library's; both solving every QP of ``outs`` once on its own
    copies), and the mean DAQP iteration count."""
    L = solver._L
    items = []
    for out in outs:
        buf, sense = out.copy(), solver._daqp.sense.copy()
        x, lam = np.zeros(L.nv), np.zeros(L.m)
        base, item = buf.ctypes.data, buf.itemsize
        qp = _DaqpProblem(L.nv, L.m, L.nv, None, None, base + L.o_M.start * item, base + L.o_bu.start * item,
                          base + L.o_bl.start * item, sense.ctypes.data)
        res = _DaqpResult()
        res.x, res.lam = x.ctypes.data, lam.ctypes.data
        items.append((buf, sense, x, lam, qp, res))
    settings = ctypes.byref(solver._daqp.settings)
    calls = []
    for fn in (solver._daqp._fn, solver._cfun.lib.sharedenv_nmpc_ldp):
        fn.argtypes = [ctypes.c_void_p] * 3
        args = [(ctypes.byref(res), ctypes.byref(qp), settings) for *_, qp, res in items]
        # items stays referenced: the structs point into its arrays
        calls.append(lambda fn=fn, args=args, keep=items: [fn(*a) for a in args])
    calls[0]()
    return calls, float(np.mean([res.iter for *_, res in items]))


def _evasive_qps(count: int) -> tuple[SharedSteeringNMPC, list[np.ndarray]]:
    """An evasive controller and ``count`` of its QPs with a random share of the general bounds tightened."""
    solver = SharedSteeringNMPC(EVASIVE_NMPC)
    L, rng, outs = solver._L, np.random.default_rng(3), []
    general = np.arange(L.nv, L.m)
    while len(outs) < count:
        x0 = np.zeros(NX)
        x0[P_VX], x0[P_EY] = rng.uniform(15.0, 30.0), rng.normal(0.0, 1.0)
        solver._pack(x0, float(rng.uniform(0.0, 14.0)), None, None, None)
        solver._p[L.p_u] = rng.normal(0.0, 1.0, EVASIVE_NMPC.N)
        if solver._cfun() != 0:
            continue
        out = solver._cfun.out.copy()
        out[L.o_bu][general] -= np.abs(rng.normal(0.0, 0.3, general.size)) * (rng.random(general.size) < 0.15)
        outs.append(out)
    return solver, outs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    print(calibration_line())
    fused, stepwise = SharedSteeringNMPC(CORRECTIVE_NMPC), SharedSteeringNMPC(CORRECTIVE_NMPC)
    if fused._fused is None:
        raise SystemExit("no compiled one-call solve on this installation")
    stepwise._fused = None
    x0 = np.zeros(NX)
    x0[P_VX], x0[P_EY] = 25.0, 0.5
    job = fused._fused
    fused.solve(x0, 6.0)                        # the packed problem the QP build is timed on
    solve, c_only, build, old = _cpu_us([lambda: fused.solve(x0, 6.0), job, job.kernel,
                                         lambda: stepwise.solve(x0, 6.0)], args.calls, args.repeats)
    glue = solve - c_only
    print(f"solve() {solve:.1f} us; its C entry {c_only:.1f} us (QP build {build:.1f} us); Python glue {glue:.1f} us "
          f"({100 * glue / solve:.1f} % of the solve); step-by-step Python path {old:.1f} us "
          f"(glue {old - c_only:.1f} us)")
    for name, (solver, outs) in (("corrective QP", (fused, [job.kernel.out.copy()])),
                                 ("20 evasive QPs, tightened bounds", _evasive_qps(20))):
        calls, iters = _qp_calls(solver, outs)
        lib, own = _cpu_us(calls, max(1, args.calls // len(outs)), args.repeats)
        print(f"{name} ({iters:.1f} iterations on average): libdaqp.so {lib / len(outs):.1f} us, the kernel "
              f"library's solver {own / len(outs):.1f} us per QP ({lib / own:.2f}x)")


if __name__ == "__main__":
    main()
