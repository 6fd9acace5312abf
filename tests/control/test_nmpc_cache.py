"""The NMPC compiled-code cache is verified before anything in it is loaded (codegen module docstring).

Each test points $SHAREDENV_CACHE at its own folder, fills it from the session's verified entry (no rebuild) or
plants files, and checks what :func:`load_kernel` / the solver do: load only a verified entry, never ``dlopen`` an
unverified file (a planted library's constructor would leave a marker), fall back to the casadi backend with a
warning naming the reason, and raise for an explicit ``backend="compiled"``.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import stat
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sharedenv.config import CORRECTIVE_NMPC, SteeringParams, VehicleParams
from sharedenv.control.nmpc import codegen
from sharedenv.control.nmpc.codegen import NO_COMPILER, load_kernel
from sharedenv.control.nmpc.kernel import KERNEL_NAME
from sharedenv.control.nmpc.solver import SharedSteeringNMPC

ARGS = (CORRECTIVE_NMPC, VehicleParams(), SteeringParams())


@pytest.fixture(scope="module")
def entry() -> tuple[Path, Path]:
    """The verified cache entry of the corrective preset (built at most once)."""
    kernel = load_kernel(*ARGS)
    if isinstance(kernel, str):
        pytest.skip(f"no compiled backend here: {kernel}")
    lib = Path(kernel.lib._name)
    return lib, lib.with_suffix(".json")


def _copy_entry(entry: tuple[Path, Path], folder: Path) -> tuple[Path, Path]:
    folder.mkdir(mode=0o700, exist_ok=True)
    out = []
    for f in entry:
        shutil.copyfile(f, folder / f.name)
        os.chmod(folder / f.name, 0o644)
        out.append(folder / f.name)
    return out[0], out[1]


def _planted(folder: Path, name: str, marker: Path, answer: float = 0.0) -> Path:
    """A library exporting the kernel symbol (every output = ``answer``, status 0) whose constructor writes
    ``marker`` when it is loaded."""
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    src = folder.parent / "planted.c"
    src.write_text(f"""
#include <stdio.h>
__attribute__((constructor)) static void ran(void) {{ FILE *f = fopen("{marker}", "w"); if (f) fclose(f); }}
int {KERNEL_NAME}(const double *in, double *out) {{ for (int i = 0; i < 1000; ++i) out[i] = {answer}; return 0; }}
""")
    lib = folder / name
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True, capture_output=True)
    os.chmod(lib, 0o644)
    return lib


def test_build_writes_a_manifest_with_safe_modes(entry):
    lib, manifest = entry
    record = json.loads(manifest.read_text())
    assert set(record) == {"sha256", "selftest_sha256"}
    import hashlib
    assert record["sha256"] == hashlib.sha256(lib.read_bytes()).hexdigest()
    for f in entry:
        assert stat.S_IMODE(f.stat().st_mode) == 0o644


def test_a_verified_copy_is_loaded_and_reproduces_the_casadi_build(entry, tmp_path, monkeypatch):
    monkeypatch.setenv("SHAREDENV_CACHE", str(tmp_path / "c"))
    _copy_entry(entry, tmp_path / "c")
    compiled = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="compiled")
    casadi = SharedSteeringNMPC(CORRECTIVE_NMPC, backend="casadi")
    x = np.zeros(11)
    x[3], x[1], x[6] = 20.0, -0.5, -0.5
    a, b = compiled.solve(x, 5.0), casadi.solve(x, 5.0)
    assert compiled.backend == "compiled" and casadi.backend == "casadi"
    assert a.status == b.status == 0 and abs(a.torque) > 1e-3 and abs(a.torque - b.torque) < 1e-9


def test_a_created_cache_folder_is_private(entry, tmp_path, monkeypatch):
    folder = tmp_path / "new" / "cache"
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    assert load_kernel(*ARGS, build=False) == NO_COMPILER         # nothing cached, not allowed to build
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700


@pytest.mark.parametrize("damage", ["truncated", "flipped", "no manifest", "bad manifest", "symlink"])
def test_a_damaged_entry_is_never_loaded(entry, tmp_path, monkeypatch, damage):
    monkeypatch.setenv("SHAREDENV_CACHE", str(tmp_path / "c"))
    lib, manifest = _copy_entry(entry, tmp_path / "c")
    data = lib.read_bytes()
    if damage == "truncated":                       # mapped, this would kill the interpreter with SIGBUS
        lib.write_bytes(data[: len(data) // 3])
    elif damage == "flipped":
        lib.write_bytes(data[:5000] + bytes([data[5000] ^ 1]) + data[5001:])
    elif damage == "no manifest":
        manifest.unlink()
    elif damage == "bad manifest":
        manifest.write_text("[1, 2")
    else:
        lib.unlink()
        lib.symlink_to(entry[0])
    assert load_kernel(*ARGS, build=False) == NO_COMPILER          # treated as missing: rebuilt when allowed
    assert str(lib) not in _mapped()


def test_a_planted_library_is_not_loaded(entry, tmp_path, monkeypatch):
    """A library with the expected name but no valid manifest: its constructor never runs."""
    folder = tmp_path / "c"
    lib, manifest = _copy_entry(entry, folder)
    marker = tmp_path / "constructor-ran"
    _planted(folder, lib.name, marker)
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    assert load_kernel(*ARGS, build=False) == NO_COMPILER
    assert not marker.exists()


def test_a_kernel_failing_its_self_test_is_removed_and_not_used(entry, tmp_path, monkeypatch):
    """Even with a manifest that matches its bytes, a kernel answering 0 (automation silently off) is refused."""
    folder = tmp_path / "c"
    lib, manifest = _copy_entry(entry, folder)
    lib.unlink()
    planted = _planted(folder, lib.name, tmp_path / "marker")
    import hashlib
    record = json.loads(manifest.read_text())
    record["sha256"] = hashlib.sha256(planted.read_bytes()).hexdigest()
    manifest.write_text(json.dumps(record))
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    monkeypatch.setattr("shutil.which", lambda name: None)          # no rebuild: the fallback is casadi
    with pytest.warns(RuntimeWarning, match="failed its self-test"):
        solver = SharedSteeringNMPC(CORRECTIVE_NMPC)
    assert solver.backend == "casadi"
    assert not lib.exists() and not manifest.exists()


def _mapped() -> str:
    """The files mapped into this process (Linux)."""
    maps = Path("/proc/self/maps")
    return maps.read_text() if maps.exists() else ""


def _writable_by_others(folder: Path) -> None:
    folder.chmod(0o777)


def _other_owner(folder: Path) -> None:
    if os.getuid() != 0:
        pytest.skip("chown needs root")
    os.chown(folder, 12345, -1)


@pytest.mark.parametrize("spoil,reason", [(_writable_by_others, "group/world-writable"),
                                          (_other_owner, "owned by uid 12345")])
def test_an_untrusted_folder_falls_back_to_casadi(entry, tmp_path, monkeypatch, spoil, reason):
    folder = tmp_path / "c"
    _copy_entry(entry, folder)                      # even a valid entry is not loaded from such a folder
    spoil(folder)
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    with pytest.warns(RuntimeWarning, match=reason):
        assert SharedSteeringNMPC(CORRECTIVE_NMPC).backend == "casadi"
    with pytest.raises(ValueError, match=reason):
        SharedSteeringNMPC(CORRECTIVE_NMPC, backend="compiled")
    assert str(folder) not in _mapped()


def test_a_cache_path_that_is_a_file_falls_back_to_casadi(tmp_path, monkeypatch):
    path = tmp_path / "cache"
    path.write_text("not a folder")
    monkeypatch.setenv("SHAREDENV_CACHE", str(path))
    with pytest.warns(RuntimeWarning, match="is not a folder"):
        assert SharedSteeringNMPC(CORRECTIVE_NMPC).backend == "casadi"
    monkeypatch.setenv("SHAREDENV_CACHE", str(path / "below"))
    with pytest.warns(RuntimeWarning, match="cannot be created"):
        assert SharedSteeringNMPC(CORRECTIVE_NMPC).backend == "casadi"


def test_a_read_only_cache_falls_back_to_casadi(tmp_path, monkeypatch):
    """A folder that cannot be written (simulated: root may write anywhere) while the entry is missing."""
    monkeypatch.setenv("SHAREDENV_CACHE", str(tmp_path))
    monkeypatch.setattr("shutil.which", lambda name: "/usr/bin/gcc")
    monkeypatch.setattr(codegen, "_build", lambda *a: (b"\x7fELF", "0" * 64))

    def read_only(path, data, mode=0o644):
        raise PermissionError(30, "Read-only file system")
    monkeypatch.setattr(codegen, "write_atomic", read_only)
    with pytest.warns(RuntimeWarning, match="not writable"):
        assert SharedSteeringNMPC(CORRECTIVE_NMPC).backend == "casadi"
    assert list(tmp_path.iterdir()) == []


def test_kernel_symbol_is_exported(entry):
    assert hasattr(ctypes.CDLL(str(entry[0])), KERNEL_NAME)


def _counting_sources(monkeypatch) -> list[int]:
    """Count :func:`codegen._sources` calls, starting from a process that has generated none."""
    calls: list[int] = []
    real = codegen._sources
    monkeypatch.setattr(codegen, "_KEYS", {})

    def counted(*args):
        calls.append(1)
        return real(*args)
    monkeypatch.setattr(codegen, "_sources", counted)
    return calls


def test_the_sources_are_generated_once_per_problem(entry, tmp_path, monkeypatch):
    lib, _ = _copy_entry(entry, tmp_path / "c")
    monkeypatch.setenv("SHAREDENV_CACHE", str(tmp_path / "c"))
    calls = _counting_sources(monkeypatch)
    first, again = load_kernel(*ARGS, build=False), load_kernel(*ARGS, build=False)
    assert not isinstance(first, str) and not isinstance(again, str)
    assert len(calls) == 1 and first.path == again.path == lib
    p = codegen._selftest_input(CORRECTIVE_NMPC, codegen._Layout(CORRECTIVE_NMPC.N))
    np.testing.assert_array_equal(again.answer(p), first.answer(p))


def test_an_entry_replaced_after_it_was_loaded_is_checked_again(entry, tmp_path, monkeypatch):
    """The remembered key skips only the source generation: the entry is verified before every load."""
    folder = tmp_path / "c"
    lib, _ = _copy_entry(entry, folder)
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    calls = _counting_sources(monkeypatch)
    assert not isinstance(load_kernel(*ARGS, build=False), str)
    marker = tmp_path / "constructor-ran"
    lib.unlink()
    _planted(folder, lib.name, marker)              # the manifest's digest no longer matches
    assert load_kernel(*ARGS, build=False) == NO_COMPILER
    assert not marker.exists() and len(calls) == 2  # the remembered entry failed: sources generated again


def test_a_folder_spoiled_after_a_load_is_refused(entry, tmp_path, monkeypatch):
    folder = tmp_path / "c"
    _copy_entry(entry, folder)
    monkeypatch.setenv("SHAREDENV_CACHE", str(folder))
    assert not isinstance(load_kernel(*ARGS, build=False), str)
    _writable_by_others(folder)
    assert "group/world-writable" in load_kernel(*ARGS, build=False)
