"""Python glue of one compiled NMPC solve: the whole ``solve()`` vs its one C call, CPU time per call.

    .venv/bin/python benchmarks/bench_nmpc_glue.py [--calls 300] [--repeats 7]

The same corrective problem is solved repeatedly (warm working set, 1-2 DAQP iterations): ``solve()`` (shape
checks, packing, the C entry ``sharedenv_nmpc_solve``, the NmpcSolution), the C entry alone, its QP build alone
(``sharedenv_nmpc_qp_c``; the rest of the C entry is DAQP and the post-processing) and the previous step-by-step
path (QP-build call, DAQP call, numpy post-processing) for comparison; glue = solve - C entry.
Best of ``--repeats`` interleaved blocks of ``--calls`` calls, ``time.process_time`` (other jobs do not count).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from calibration import calibration_line

from sharedenv.config import CORRECTIVE_NMPC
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


if __name__ == "__main__":
    main()
