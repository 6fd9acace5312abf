"""The physics layers (level 1-2) import neither gymnasium nor highway-env (contracts.md, layering)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

LAYER_2 = ["sharedenv.config", "sharedenv.vehicle", "sharedenv.steering", "sharedenv.episode_log",
           "sharedenv.observation", "sharedenv.arbitration", "sharedenv.kpi"]
FORBIDDEN = ("gymnasium", "highway_env", "pygame")


def _present(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def test_physics_layers_import_no_gym_or_highway_env() -> None:
    # sharedenv/__init__ registers the envs when gymnasium is importable: block it to see what the layers need.
    modules = [m for m in LAYER_2 if _present(m)]
    assert {"sharedenv.config", "sharedenv.vehicle", "sharedenv.steering"} <= set(modules)
    code = (
        "import sys, importlib\n"
        "import sharedenv\n"
        f"for name in {FORBIDDEN!r}:\n"
        "    for k in [k for k in sys.modules if k == name or k.startswith(name + '.')]:\n"
        "        del sys.modules[k]\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        f"        if name.split('.')[0] in {FORBIDDEN!r}:\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        f"bad = [k for k in sys.modules if k.split('.')[0] in {FORBIDDEN!r}]\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_plain_import_of_vehicle_and_steering_loads_no_gym_modules() -> None:
    # Without the blocker: importing the physics modules directly must not pull in highway_env either.
    code = ("import sys\nimport sharedenv.vehicle, sharedenv.steering\n"
            "print(any(k.split('.')[0] == 'highway_env' for k in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr
