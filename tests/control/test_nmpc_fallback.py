"""Without a compiler (and no cached build) the NMPC falls back to the CasADi backend with a clear warning."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sharedenv.config import CORRECTIVE_NMPC
from sharedenv.control.nmpc import solver as solver_module
from sharedenv.control.nmpc.model import lane_local_state
from sharedenv.control.nmpc.solver import SharedSteeringNMPC


def test_auto_backend_without_compiler_warns_and_solves_with_casadi(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(solver_module, "_compiled_library", lambda *a, **k: None)
    monkeypatch.setattr(solver_module.shutil, "which", lambda name: None)
    with pytest.warns(RuntimeWarning, match=r"compiled NMPC cannot be built \(no gcc on PATH\).*CasADi backend"):
        nmpc = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="auto")
    assert nmpc.backend == "casadi"
    x0 = lane_local_state(0.5, 0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0)     # 0.5 m left of the lane centre
    sol = nmpc.solve(x0, 4.0, curvature=np.zeros(CORRECTIVE_NMPC.N + 1))
    assert sol.status >= 0 and sol.torque < 0.0      # steers back right
    with pytest.raises(ValueError, match="backend='compiled'"):
        SharedSteeringNMPC(CORRECTIVE_NMPC, backend="compiled")


def test_explicit_casadi_backend_does_not_warn() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert SharedSteeringNMPC(CORRECTIVE_NMPC, backend="casadi").backend == "casadi"
