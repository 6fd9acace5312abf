"""The compiled NMPC kernel's arithmetic on another platform: built for aarch64 with the library's own flags
(``codegen._CFLAGS``), it has no fused multiply-add (gcc contracts a·b + c by default there) and calls nothing
of the C library but ``sincos`` and ``sqrt`` (and exact helpers), so its operations are the IEEE ones of the
x86-64 build. Runs where a cross compiler is installed (Debian: ``gcc-aarch64-linux-gnu``); skipped elsewhere.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from sharedenv.config import NMPC_PRESETS, SteeringParams, VehicleParams
from sharedenv.control.nmpc import codegen

CROSS = "aarch64-linux-gnu-"
pytestmark = pytest.mark.skipif(shutil.which(CROSS + "gcc") is None or shutil.which(CROSS + "objdump") is None,
                                reason="no aarch64 cross compiler (Debian: gcc-aarch64-linux-gnu)")

FUSED = re.compile(r"\s(fmadd|fmsub|fnmadd|fnmsub|fmla|fmls)\s")
"""aarch64's fused multiply-add instructions (scalar and vector)."""
ALLOWED_CALLS = {"sincos", "sqrt", "fmax", "fmin", "fabs", "memcpy", "memmove", "memset"}
"""C library functions the kernel may call: exact ones, ``sqrt`` (IEEE: correctly rounded) and ``sincos``, whose
results are the C library's (README, Determinism)."""


def _build(tmp_path: Path, use_case: str, flags: list[str]) -> Path:
    sources, _ = codegen._sources(NMPC_PRESETS[use_case], VehicleParams(), SteeringParams(), tmp_path)
    lib = tmp_path / f"kernel{len(flags)}.so"
    subprocess.run([CROSS + "gcc", *flags, "-o", str(lib), *map(str, sources), "-lm"], check=True,
                   capture_output=True, timeout=600)
    return lib


def _fused(lib: Path) -> int:
    listing = subprocess.run([CROSS + "objdump", "-d", str(lib)], check=True, capture_output=True, text=True).stdout
    return len(FUSED.findall(listing))


@pytest.mark.slow
@pytest.mark.parametrize("use_case", sorted(NMPC_PRESETS))
def test_the_aarch64_kernel_has_no_fused_multiply_add_and_calls_only_sincos_and_sqrt(tmp_path, use_case):
    lib = _build(tmp_path, use_case, codegen._CFLAGS)
    assert _fused(lib) == 0
    symbols = subprocess.run([CROSS + "nm", "-D", "--undefined-only", str(lib)], check=True, capture_output=True,
                             text=True).stdout.split()
    called = {s.split("@")[0] for s in symbols if "@" in s and not s.startswith("_")}
    assert called <= ALLOWED_CALLS, called - ALLOWED_CALLS
    # the check can fail: without -ffp-contract=off gcc fuses hundreds of products and sums
    assert _fused(_build(tmp_path, use_case, [f for f in codegen._CFLAGS if f != "-ffp-contract=off"])) > 100
