"""The README's worked examples and a few of its commands, run as written (from a copy of the repo's layout)."""

from __future__ import annotations

import importlib.util
import shlex
import shutil
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from sharedenv.control.arbitration.base import ArbitrationContext

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _in_readme(command: str) -> list[str]:
    assert command in README, f"README no longer shows {command!r}"
    return shlex.split(command)


def test_custom_arbitration_decides_the_documented_authority() -> None:
    ex = _example("custom_arbitration")
    arb = ex.GapArbitration(low=2.0, high=8.0, near=40.0, far=150.0)
    def ctx(e_y: float, dtc: float) -> ArbitrationContext:
        return ArbitrationContext(t=0.0, e_y=e_y, e_y_rate=0.0, dtc_oncoming=dtc, rel_speed_oncoming=40.0,
                                  torque_driver=0.0)
    assert arb.decide(ctx(1.0, 95.0)).authority == pytest.approx(5.0)        # half way: 2 + 0.5·6
    assert arb.decide(ctx(1.0, 10.0)).authority == pytest.approx(8.0)        # closer than `near`: high
    assert arb.decide(ctx(0.2, 10.0)).authority == 2.0                       # in its lane: low
    d = arb.decide(ctx(1.0, float("inf")))
    assert d.authority == 2.0 and d.mode == "assist" and d.ey_upper.shape == (31,)


def test_custom_arbitration_script_runs_as_written(monkeypatch: pytest.MonkeyPatch) -> None:
    argv = _in_readme("python examples/custom_arbitration.py --duration 3")
    results = _example("custom_arbitration").main(argv[2:])
    assert set(results) == {"fuzzy", "gap"}
    gap = results["gap"]
    assert gap["l"] == 60 and gap["authority_mean"] == pytest.approx(2.0)    # 3 s in the lane: λ = low


def test_custom_scenario_script_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    argv = _in_readme("python examples/custom_scenario.py --out runs/scenarios --duration 2")
    out = _example("custom_scenario").main(argv[2:])
    assert out["path"] == Path("runs/scenarios/corrective_dense_fog.toml") and out["path"].is_file()
    assert 50.0 <= out["visibility"] <= 80.0 and out["kpis"]["l"] == 40


def test_readme_commands_run_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from sharedenv.cli.main import main

    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    argv = _in_readme("sharedenv questionnaire examples/questionnaire_example.csv --out runs/questionnaire")
    assert main(argv[1:]) == 0
    assert (tmp_path / "runs" / "questionnaire" / "questionnaire.json").is_file()
    argv = _in_readme("sharedenv trace evasive --driver 1 --seed 0")
    assert main(argv[1:]) == 0
    assert (tmp_path / "runs" / "trace_evasive_D1_0.png").is_file()
    assert "trace: runs/trace_evasive_D1_0.png" in capsys.readouterr().out


def test_readme_sb3_snippet_runs_as_written() -> None:
    block = next(b for b in README.split("```python\n")[1:] if "make_vec_env(" in b).split("```")[0]
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)      # the README's own code, as printed
    venv = scope["venv"]
    venv.reset()
    _, _, dones, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert not dones.any() and len(infos) == 2
    # the Monitor carries info["kpis"] into info["episode"] at an episode end (tests/envs/test_ecosystem.py)
    assert [m.info_keywords for m in venv.envs] == [("kpis",), ("kpis",)]
    venv.close()
