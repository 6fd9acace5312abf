"""Study report from synthetic KPIs: kpis dict, conventions, intervals, matching, verdicts, figures."""

from __future__ import annotations

import csv
import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

from sharedenv.episode_log import LOG_COLUMNS, EpisodeLog
from sharedenv.kpi import KPI_VERSION, EpisodeKpis, EventKpis
from sharedenv.study.report import (
    PAPER,
    EpisodeRecord,
    build_kpis,
    kpis_json,
    paper_counts,
    plot_trace,
    render_report,
    safety_figure,
    summary_table,
    write_events_csv,
    write_report,
)
from sharedenv.study.stats import wilson_interval

PNG = b"\x89PNG\r\n\x1a\n"


def event(key: str, ttc: float, lat: float, crash: bool = False, departure: bool = False,
          use_case: str = "corrective") -> EventKpis:
    return EventKpis(use_case=use_case, key=key, index=0, t_start=10.0, t_end=14.0, t_meet=12.0,
                     t_return=11.0, entered=True, completed=False, crash=crash,
                     crash_target="oncoming" if crash else "", near_miss=(not crash) and ttc < 0.2,
                     off_road=lat > 1.0, road_departure=departure, left_pavement=departure, ttc=ttc,
                     dtc=5.0 * ttc, lateral_deviation=lat, max_abs_e_y=3.0, peak_e_y=3.0)


def episode(evs: list[EventKpis], conflict: float = 0.0, effort: float = 1.0) -> EpisodeKpis:
    return EpisodeKpis(use_case=evs[0].use_case if evs else "corrective", events=tuple(evs), duration=60.0,
                       steps=1200, crashed=any(e.crash for e in evs),
                       road_departure=any(e.road_departure for e in evs), overtakes_completed=1,
                       conflict_time=conflict, conflict_fraction=conflict / 60.0, driver_effort=effort,
                       authority_mean=2.0, authority_max=6.0, nmpc_failures=0, tlc_min=0.8, tlc_time_below=0.5,
                       yaw_rate_max=0.3, torque_rate_max=80.0)


def study(seeds: int = 2) -> dict[str, list[EpisodeRecord]]:
    """4 drivers × ``seeds`` episodes. Baseline: oncoming0 a near miss (0.1 s) + an off-road (1.2 m),
    oncoming1 safe; driver d0 seed 0's oncoming1 crashes. Shared: oncoming0 safe (0.5 s, 0.3 m), oncoming1
    safe, plus oncoming2 (only in shared)."""
    base, shared = [], []
    for d in range(4):
        for seed in range(seeds):
            base.append(EpisodeRecord(f"d{d}", seed, episode(
                [event("oncoming0", 0.1, 1.2), event("oncoming1", 0.6 + 0.1 * d, 0.4,
                                                     crash=(d == 0 and seed == 0))], effort=2.0)))
            shared.append(EpisodeRecord(f"d{d}", seed, episode(
                [event("oncoming0", 0.5, 0.3), event("oncoming1", 0.9 + 0.1 * d, 0.4,
                                                     departure=(d == 3 and seed == 1)),
                 event("oncoming2", math.inf, 0.3)], conflict=1.0 + d, effort=1.5)))
    return {"baseline": base, "shared": shared}


def test_kpis_counts_in_both_conventions_with_intervals() -> None:
    k = build_kpis(study(), "corrective")
    assert k["kpi_version"] == KPI_VERSION and k["reference"] == "baseline"
    assert k["kpi_config"]["off_road_corrective"] == 1.0 and k["kpi_config"]["off_road_evasive"] == 1.5
    b = k["conditions"]["baseline"]
    # 8 episodes: 8 near misses that are also off-roads, 1 crash, 7 safe
    assert b["counts"]["overlapping"] == {"events": 16, "crashes": 1, "near_misses": 8, "road_departures": 0,
                                          "off_roads": 8, "safe": 7}
    assert b["counts"]["exclusive"] == {"events": 16, "crashes": 1, "near_misses": 8, "road_departures": 0,
                                        "off_roads": 0, "safe": 7}
    r = b["rates"]["overlapping"]["near_misses"]
    assert (r["k"], r["n"], r["rate"]) == (8, 16, 0.5)
    assert r["ci"] == pytest.approx(list(wilson_interval(8, 16)), abs=1e-6)
    ttc = k["conditions"]["shared"]["distributions"]["ttc"]
    # sorted: 8 × 0.5, 0.9 0.9 1.0 1.0 1.1 1.1 1.2 1.2, 8 × inf -> median between 1.0 and 1.1; q3 = inf
    assert ttc["median"] == pytest.approx(1.05) and ttc["q3"] is None
    lo, hi = ttc["median_ci"]
    assert lo <= 1.05 and (hi is None or hi >= 1.05)
    json.dumps(k, allow_nan=False)


def test_matched_events_and_one_condition_events_are_listed() -> None:
    k = build_kpis(study(), "corrective")
    t = k["tests"]["shared_vs_baseline"]
    assert t["matched_events"] == 16
    assert t["ids_only_reference"] == [] and len(t["ids_only_compared"]) == 8
    assert "d0/0/oncoming2" in k["events"]["ids_only_in"]["shared"]
    # near miss: 8 of 8 discordant pairs in favour of shared -> exact McNemar p = 2 / 2^8
    nm = t["matched_mcnemar"]["near_miss"]
    assert nm["p_value"] == pytest.approx(2 / 2 ** 8, abs=1e-6) and nm["effect_size"] == pytest.approx(-0.5)
    assert t["matched_wilcoxon"]["ttc"]["effect_size"] == 1.0
    assert t["per_driver_wilcoxon"]["near_miss_rate"]["p_value"] == pytest.approx(2 / 16)
    text = render_report(k)
    assert "only in `shared` (8)" in text and "`d0/0/oncoming2`" in text


def test_verdicts_need_enough_events_and_a_supporting_test() -> None:
    small = render_report(build_kpis(study(seeds=2), "corrective"))
    assert "not enough events (16 matched < 20)" in small and "is lower (better)" not in small
    big = render_report(build_kpis(study(seeds=4), "corrective"))
    assert "- near miss per event: **`shared` is lower (better) than `baseline`**" in big
    assert "- crash per event: no significant difference" in big


def test_kpis_byte_identical_and_order_independent() -> None:
    first = kpis_json(build_kpis(study(), "corrective"))
    assert kpis_json(build_kpis(study(), "corrective")) == first
    shuffled = {name: random.Random(1).sample(recs, len(recs)) for name, recs in reversed(study().items())}
    assert kpis_json(build_kpis(shuffled, "corrective")) == first


def test_report_tables_both_conventions_beside_the_paper() -> None:
    text = render_report(build_kpis(study(), "corrective"), {"Safety assessment": "safety.png"})
    for section in ("# Corrective study", "## Safety assessment (Table 3 layout), overlapping",
                    "## Safety assessment (Table 3 layout), exclusive", "## Does the compared condition",
                    "## Distributions over events", "## Beyond the paper", "## Statistical tests",
                    "### shared vs baseline", "## Figures", "![Safety assessment](safety.png)"):
        assert section in text
    assert "| 1.1 | # Correction events | 16 | 24 | 46 | 41 |" in text
    lo, hi = wilson_interval(26, 46)
    assert f"26 (56.5 % [{100 * lo:.1f}, {100 * hi:.1f}])" in text
    assert "| 1.5 | # Off-roads | 8 (50.0 %" in text            # overlapping
    assert "| 1.5 | # Off-roads | 0 (0.0 %" in text             # exclusive
    assert "12.2 %" in text                                     # the text-vs-table footnote
    assert summary_table(build_kpis(study(), "corrective")).startswith("## Safety assessment")


def test_paper_counts_and_footnote_for_the_overlapping_evasive_baseline() -> None:
    pc = paper_counts("evasive")
    assert pc["baseline"]["flag_sum"] == 7 + 28 + 41 == 76
    assert not pc["baseline"]["consistent_exclusive"] and pc["baseline"]["safe_if_exclusive"] is None
    assert pc["shared"]["safe_if_exclusive"] == 81 - 2 - 16 - 22 == 41
    assert paper_counts("corrective")["baseline"]["safe_if_exclusive"] == 46 - 26 - 6 == 14
    recs = {name: [EpisodeRecord(r.driver, r.seed, episode(
        [event(e.key, e.ttc, e.lateral_deviation * 1.4, e.crash, e.road_departure, "evasive")
         for e in r.kpis.events])) for r in rs] for name, rs in study().items()}
    text = render_report(build_kpis(recs, "evasive"))
    assert "## Safety assessment (Table 4 layout)" in text
    assert "| 2.1 | # Evasion events | 16 | 24 | 72 | 81 |" in text
    assert "76 outcomes for 72 events" in text and "| — [^1] | ≥ 41 |" in text


@pytest.mark.parametrize("use_case", ["corrective", "evasive"])
def test_safety_figure_draws_no_negative_bar(use_case: str) -> None:
    fig = safety_figure(build_kpis(study(), use_case))
    heights = [p.get_height() for ax in fig.axes for p in ax.patches]
    assert heights and min(heights) >= 0.0
    paper = PAPER[use_case]["baseline"]
    exclusive_safe = paper["events"] - paper["crashes"] - paper["near_misses"] - paper["off_roads"]
    expected = 100.0 * exclusive_safe / paper["events"]
    overlapping = fig.axes[0]
    if exclusive_safe < 0:        # evasive: -4 -> no paper bar drawn for it, nothing below zero
        assert all(h >= 0.0 for h in heights)
    else:
        assert any(abs(p.get_height() - expected) < 1e-9 for p in overlapping.patches)
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_events_csv(tmp_path: Path) -> None:
    path = write_events_csv(study(), tmp_path / "events.csv")
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == 16 + 24
    assert (rows[0]["condition"], rows[0]["event_id"], rows[0]["outcome"]) == ("baseline", "d0/0/oncoming0",
                                                                              "near_miss")
    assert any(r["ttc"] == "" for r in rows)  # inf -> empty cell


def synthetic_log(n: int = 200) -> EpisodeLog:
    cols = {k: np.zeros(n) for k in LOG_COLUMNS}
    t = (np.arange(n) + 1) * 0.05
    cols.update(t=t, v_x=np.full(n, 20.0), e_y=2.5 * np.exp(-((t - 5.0) / 1.5) ** 2),
                authority=np.clip(t - 3.0, 0, 6), torque_mpc=-np.sin(t), torque_motor=-0.9 * np.sin(t),
                torque_driver=np.sin(t), torque_mpc_rate=-np.cos(t) * 20, yaw_rate=0.2 * np.cos(t),
                ey_upper_min=np.full(n, 5.0), lead_gap=np.full(n, 30.0), oncoming_gap=np.full(n, 80.0),
                oncoming_closing_speed=np.full(n, 40.0), dtc_oncoming=np.full(n, 80.0),
                nmpc_status=np.where(t > 3.0, 0.0, -1.0))
    for k in ("ttc", "ttc_oncoming", "dtc", "dtc_moto", "dtc_lead", "moto_e_y"):
        cols[k] = np.full(n, np.inf)
    return EpisodeLog.from_columns(cols, {"driver": "D3", "seed": 7, "condition": "shared", "spec": {}})


def test_write_report_and_figures(tmp_path: Path) -> None:
    paths = write_report(study(), "corrective", tmp_path, trace=synthetic_log())
    for key in ("kpis", "events", "report", "safety", "distributions", "trace"):
        assert paths[key].is_file()
    for key in ("safety", "distributions", "trace"):
        assert paths[key].read_bytes()[:8] == PNG
    report = paths["report"].read_text()
    assert "trace.png" in report and "distributions.png" in report
    assert paths["kpis"].read_text() == kpis_json(build_kpis(study(), "corrective"))
    assert plot_trace(synthetic_log(), "evasive", tmp_path / "ev.png").read_bytes()[:8] == PNG


def test_trace_title_names_the_episode_and_hides_bounds_where_the_nmpc_is_off(monkeypatch, tmp_path) -> None:
    import sharedenv.study.report as report

    captured = {}
    real = report.save_png

    def keep(fig, path):
        captured["fig"] = fig
        captured["title"] = fig.axes[0].get_title()
        captured["upper"] = [ln for ln in fig.axes[4].lines if "upper" in str(ln.get_label())][0].get_ydata()
        captured["labels"] = [str(ln.get_label()) for ln in fig.axes[1].lines]
        return real(fig, path)

    monkeypatch.setattr(report, "save_png", keep)
    plot_trace(synthetic_log(), "corrective", tmp_path / "t.png")
    assert "driver D3" in captured["title"] and "seed 7" in captured["title"] and "shared" in captured["title"]
    t = synthetic_log()["t"]
    assert np.isnan(captured["upper"][t <= 3.0]).all() and np.isfinite(captured["upper"][t > 3.0]).all()
    assert {"T_mpc", "T_motor", "T_driver"} <= set(captured["labels"])
    assert len(captured["fig"].axes) == 6          # ... and a DTC/TTC panel


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="use_case"):
        build_kpis(study(), "overtake")
    with pytest.raises(ValueError, match="reference"):
        build_kpis(study(), "corrective", reference="nope")


def test_conditions_keep_the_given_order_in_tables_figures_and_csv(tmp_path: Path) -> None:
    results = study()
    assert sorted(results) == ["baseline", "shared"]
    default = build_kpis(results, "corrective")
    assert default["order"] == ["baseline", "shared"]
    given = build_kpis(results, "corrective", order=("shared", "baseline"))
    assert given["order"] == ["shared", "baseline"] and given["reference"] == "baseline"
    text = render_report(given)
    assert text.index("`shared` (") < text.index("`baseline` (")
    write_events_csv(results, tmp_path / "e.csv", order=("shared", "baseline"))
    conds = [line.split(",")[0] for line in (tmp_path / "e.csv").read_text().splitlines()[1:]]
    assert conds == sorted(conds, key=lambda c: c != "shared") and conds[0] == "shared"
    with pytest.raises(ValueError, match="each condition"):
        build_kpis(results, "corrective", order=("shared",))
