"""Sweeps: grid expansion, validation errors naming file and key, Wilson / bootstrap intervals, the table.

The run test is a small evasive sweep (an evasion event in every episode): 3 variants × 2 drivers × 1 event,
12 s episodes, in-process.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sharedenv.cli.main import main
from sharedenv.study.stats import bootstrap_ci, wilson
from sharedenv.study.sweep import COLUMNS, SweepError, load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[2]

SMALL = (ROOT / "tests" / "data" / "small_sweep.toml").read_text(encoding="utf-8")


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------------------------ config

def test_the_shipped_example_expands_to_seven_rows_with_shared_seeds():
    cfg = load_sweep(ROOT / "scenarios" / "sweeps" / "authority.toml")
    rows = cfg.rows()
    assert [r.variant.condition for r in rows] == ["baseline", "fixed:0", "fixed:2", "fixed:4", "fixed:8",
                                                  "fixed:12", "fuzzy"]
    studies = [cfg.study_config(r, "x") for r in rows]
    assert {s.seed for s in studies} == {0} and {s.n_drivers for s in studies} == {4}
    assert all(s.scenario_config().duration == 25.0 for s in studies)


def test_grid_is_variants_by_populations_by_scenarios(tmp_path):
    text = SMALL + """
[[population]]
name = "one"
n_drivers = 1

[[scenario]]
name = "short"

[[scenario]]
name = "clear"
overrides = {driver = {visibility = [300.0, 300.0]}}
"""
    cfg = load_sweep(write(tmp_path, text))
    rows = cfg.rows()
    assert len(rows) == 3 * 2 * 2
    assert rows[0].name == "baseline__two__short" and rows[-1].name == "fixed_6__one__clear"
    study = cfg.study_config(rows[-1], "x")
    sc = study.scenario_config()
    assert sc.duration == 12.0 and tuple(sc.driver.visibility) == (300.0, 300.0)  # both override levels


H = "[sweep]\nuse_case = 'evasive'\n"
V = "[[variant]]\narbitration = 'manual'\n"


@pytest.mark.parametrize("text, key", [
    (H + "events = 1\ncolour = 1\n" + V, "sweep.colour"),
    (H + "events = '2'\n" + V, "sweep.events"),
    (H + "events = true\n" + V, "sweep.events"),
    ("[sweep]\nuse_case = 'parking'\n" + V, "sweep.use_case"),
    (H, "variant"),
    (H + "[[variant]]\nname = 'x'\n", "variant[0].arbitration"),
    (H + "[[variant]]\narbitration = 'magic'\n", "variant[0].arbitration"),
    (H + "[[variant]]\narbitration = 'fixed'\nlambda = ['a']\n", "variant[0].lambda"),
    (H + "[[variant]]\narbitration = 'rules'\nlambda = [1.0]\n", "variant[0].lambda"),
    (H + "[[variant]]\narbitration = 'fuzzy'\nmethod = ['tsk']\n", "variant[0].method"),
    (H + V + V, "variant.name"),
    (H + V + "[[population]]\nn_drivers = 99\n",
     "population 'default'.n_drivers"),
    (H + V + "[[population]]\ndrivers = 'nobody'\n", "population 'nobody'.drivers"),
    (H + "[overrides]\nduration = -1.0\n" + V, "[overrides]"),
    (H + V + "[[scenario]]\nname = 'x'\n"
     "overrides = {truck = {wheels = 18}}\n", "scenario 'x'"),
    ("variant = 3\n" + H, "variant: expected an array of tables"),
    ("[sweep\nuse_case = 'evasive'\n", "invalid TOML"),
])
def test_bad_sweep_files_name_the_file_and_the_key(tmp_path, text, key):
    path = write(tmp_path, text)
    with pytest.raises(SweepError) as exc:
        load_sweep(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and key in msg, msg


def test_missing_file_and_cli_error_exit_2(tmp_path, capsys):
    with pytest.raises(SweepError, match="file not found"):
        load_sweep(tmp_path / "none.toml")
    path = write(tmp_path, H + "seeds = 1\n" + V)
    with pytest.raises(SystemExit) as exc:
        main(["sweep", str(path), "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert "sweep.seeds: unknown key" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sweep", str(path), "--address", "auto"])
    assert "--address: needs --backend ray" in capsys.readouterr().err


def test_an_unreachable_ray_address_fails_fast_naming_the_argument(tmp_path, capsys):
    pytest.importorskip("ray")
    path = write(tmp_path, SMALL)
    for argv in (["sweep", str(path)], ["study", "evasive"]):
        with pytest.raises(SystemExit) as exc:  # nothing listens on port 1: refused before ray.init
            main(argv + ["--backend", "ray", "--address", "127.0.0.1:1", "--out", str(tmp_path / "o")])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "argument --address: 127.0.0.1:1: no Ray cluster answers" in err, err
    with pytest.raises(SystemExit):
        main(["study", "evasive", "--backend", "ray", "--address", "nonsense", "--out", str(tmp_path / "o")])
    assert "expected 'auto', 'HOST:PORT' or 'ray://HOST:PORT'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------------ statistics

def test_wilson_interval_against_hand_computed_values():
    # k = 3, n = 10, z = 1.959964: the Wilson score interval [0.1078, 0.6032]
    p, lo, hi = wilson(3, 10)
    assert p == 0.3
    assert lo == pytest.approx(0.107791, abs=1e-6) and hi == pytest.approx(0.603222, abs=1e-6)
    assert wilson(0, 5)[1] == 0.0 and wilson(5, 5)[2] == 1.0
    assert wilson(0, 0) == (None, None, None)


def test_bootstrap_is_seeded_and_covers_the_estimate():
    values = [1.0, 2.0, 3.0, 4.0, 100.0, math.inf]
    a = bootstrap_ci(values, "median", 0.95, 1000, np.random.default_rng(1))
    b = bootstrap_ci(values, "median", 0.95, 1000, np.random.default_rng(1))
    assert a == b and a[0] == 3.5 and a[1] <= a[0] <= a[2]
    assert a[2] == math.inf  # a median between a finite value and inf is inf, never nan
    m = bootstrap_ci([2.0] * 5, "mean", 0.9, 200, np.random.default_rng(0))
    assert m == (2.0, 2.0, 2.0)
    assert bootstrap_ci([], "mean", 0.9, 200, np.random.default_rng(0)) == (None, None, None)


# ------------------------------------------------------------------------------------------------ run

@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    path = write(root, SMALL)
    doc = run_sweep(load_sweep(path), root / "out", workers=1, progress=False)
    return root / "out", doc, path


@pytest.mark.slow
@pytest.mark.xdist_group("sweep")
def test_concurrent_rows_on_one_pool_give_the_same_bytes(swept, tmp_path):
    """workers = 2: one worker pool for the sweep, its rows run concurrently; every file that is a result
    (sweep.json, each row's kpis.json) is byte-identical to the in-process run."""
    from sharedenv.study.run import LocalPool

    out, _, path = swept
    with LocalPool() as pool:
        run_sweep(load_sweep(path), tmp_path / "out", workers=2, backend=pool, progress=False)
        assert pool._pool is not None and pool._size == 2       # one pool served all three rows
    assert (tmp_path / "out" / "sweep.json").read_bytes() == (out / "sweep.json").read_bytes()
    for row in ("baseline", "fixed_0", "fixed_6"):
        a = (tmp_path / "out" / "studies" / row / "kpis.json").read_bytes()
        assert a == (out / "studies" / row / "kpis.json").read_bytes()


@pytest.mark.slow
@pytest.mark.xdist_group("sweep")
def test_the_table_has_one_row_per_variant_with_the_expected_columns(swept):
    out, doc, _ = swept
    assert [r["row"] for r in doc["rows"]] == ["baseline", "fixed_0", "fixed_6"]
    assert doc["columns"] == COLUMNS["evasive"]
    for col in ("crash_rate", "crash_rate_lo", "crash_rate_hi", "dtc_median_lo", "driver_effort_mean_hi",
                "authority_mean", "study"):
        assert col in doc["columns"]
    with open(out / "sweep.csv", newline="", encoding="utf-8") as fh:
        table = list(csv.DictReader(fh))
    assert [r["variant"] for r in table] == ["baseline", "fixed:0", "fixed:6"]
    assert list(table[0]) == COLUMNS["evasive"]
    md = (out / "sweep.md").read_text(encoding="utf-8")
    assert md.count("\n| fixed_") == 2 and "| baseline |" in md
    assert (out / "sweep.png").stat().st_size > 10_000
    for r in doc["rows"]:
        assert r["episodes"] == 2 and r["events"] >= 2  # evasive: an event in every episode
        for k in ("crash_rate", "near_miss_rate", "driver_effort_mean"):
            assert r[f"{k}_lo"] <= r[k] <= r[f"{k}_hi"]
        kpis = json.loads((out / r["study"] / "kpis.json").read_text(encoding="utf-8"))
        cond = kpis["conditions"][r["arbitration"]]
        assert cond["counts"]["overlapping"]["events"] == r["events"]
        assert cond["counts"]["overlapping"]["crashes"] == round(r["crash_rate"] * r["events"])
    # the λ = 0 row commands no authority; the λ = 6 row's mean authority is 6 N·m
    by = {r["row"]: r for r in doc["rows"]}
    assert by["fixed_0"]["authority_mean"] == 0.0
    assert by["fixed_6"]["authority_mean"] == pytest.approx(6.0, abs=1e-6)


@pytest.mark.slow
@pytest.mark.xdist_group("sweep")  # shares the module fixture's sweep
def test_a_rerun_resumes_every_study_and_writes_the_same_table(swept, tmp_path, capsys):
    out, doc, path = swept
    before = {n: (out / n).read_bytes() for n in ("sweep.json", "sweep.csv", "sweep.md")}
    code = main(["sweep", str(path), "--workers", "1", "--out", str(out), "--no-progress"])
    assert code == 0
    assert {n: (out / n).read_bytes() for n in before} == before
    timing = json.loads((out / "studies" / "fixed_6" / "timing.json").read_text(encoding="utf-8"))
    assert timing["episodes_run"] == 0 and timing["episodes_resumed"] == 2
    assert "| fixed_6 |" in capsys.readouterr().out
