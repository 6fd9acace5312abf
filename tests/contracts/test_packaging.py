"""scenarios/ and agents/ ship inside the wheel as sharedenv/_data/..., with no top-level data packages."""

from __future__ import annotations

import importlib.resources
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA_DIRS = ("scenarios", "agents")


def _data_files(name: str) -> list[str]:
    """Files under ``name``/ that a build includes (tracked or untracked, not git-ignored)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "--", name],
                         cwd=ROOT, capture_output=True, text=True)
    if out.returncode == 0:
        files = [f for f in out.stdout.splitlines() if (ROOT / f).is_file()]
        return sorted(Path(f).relative_to(name).as_posix() for f in files)
    base = ROOT / name
    return sorted(p.relative_to(base).as_posix() for p in base.rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts and not p.name.endswith(".pyc"))


def test_symlinks_point_at_data_dirs() -> None:
    for name in DATA_DIRS:
        link = ROOT / "sharedenv" / "_data" / name
        assert link.is_symlink() and os.readlink(link) == f"../../{name}"
        assert link.resolve() == (ROOT / name).resolve() and link.is_dir()


def test_resources_resolve_in_editable_install() -> None:
    for name in DATA_DIRS:
        res = importlib.resources.files("sharedenv") / "_data" / name
        assert res.is_dir()
        assert sorted(p.name for p in res.iterdir()) == sorted(p.name for p in (ROOT / name).iterdir())


def test_wheel_contains_data_and_no_top_level_data_packages(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(tmp_path),
                          str(ROOT)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    wheels = list(tmp_path.glob("sharedenv-*.whl"))
    assert len(wheels) == 1
    names = zipfile.ZipFile(wheels[0]).namelist()
    top = {n.split("/")[0] for n in names}
    assert "agents" not in top and "scenarios" not in top
    assert top <= {"sharedenv", next(t for t in top if t.endswith(".dist-info"))}
    assert "sharedenv/physics/steering.py" in names and "sharedenv/physics/vehicle.py" in names
    for name in DATA_DIRS:
        files = _data_files(name)
        if not files:
            pytest.skip(f"{name}/ holds no files yet")
        missing = [f for f in files if f"sharedenv/_data/{name}/{f}" not in names]
        assert not missing, f"{name}/ files missing from the wheel: {missing}"


_OWN = ("sharedenv", "_editable_impl_sharedenv", "__editable__")


@pytest.mark.slow
def test_wheel_installs_with_the_rl_extra_in_a_fresh_venv(tmp_path: Path) -> None:
    """``pip install sharedenv[rl]`` from the built wheel into a new venv, offline: the dependencies are this
    environment's installed packages (seen through a path file, this checkout's own sharedenv left out), so
    pip resolves the extra and the torch pin of constraints.txt without downloading anything."""
    dist = tmp_path / "dist"
    out = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist),
                          str(ROOT)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    site_packages = next(Path(p) for p in sys.path if p.endswith("site-packages") and Path(p).is_dir())
    deps = tmp_path / "deps"
    deps.mkdir()
    for entry in site_packages.iterdir():
        if not entry.name.startswith(_OWN):
            (deps / entry.name).symlink_to(entry)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "_deps.pth").write_text(f"import site; site.addsitedir({str(deps)!r})\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["NUMBA_DISABLE_JIT"] = "1"     # the installed copy would recompile the 1 kHz loop (tested elsewhere)
    out = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-index", "--find-links",
                          str(dist), "-c", str(ROOT / "constraints.txt"), "sharedenv[rl]"],
                         capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    check = ("import gymnasium as gym, numpy as np, stable_baselines3, torch, sharedenv\n"
             f"assert sharedenv.__file__.startswith({str(venv)!r}), sharedenv.__file__\n"
             "assert torch.__version__.split('+')[0] == '2.13.0', torch.__version__\n"
             "env = gym.make('sharedenv:sharedenv/Evasive-v1', scenario={'duration': 0.5})\n"
             "env.reset(seed=1)\n"
             "while True:\n"
             "    *_, term, trunc, info = env.step(np.zeros(1, np.float32))\n"
             "    if term or trunc: break\n"
             "print(info['kpis']['l'])\n")
    out = subprocess.run([str(py), "-c", check], capture_output=True, text=True, timeout=300, env=env,
                         cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip() == "10", out.stderr[-3000:]
    out = subprocess.run([str(venv / "bin" / "sharedenv"), "--help"], capture_output=True, text=True,
                         timeout=120, env=env, cwd=tmp_path)
    assert out.returncode == 0 and "study" in out.stdout
