"""Driver validation: the scripted population in manual mode against published human statistics.

:func:`run_validation` drives every driver of a population (no automation: arbitration ``manual``) through
four validation situations, each a variant of the shipped scenarios:

- **lane keeping**: the corrective road without traffic, clear weather (SDLP, TLC minima, reversal rate);
- **surprise**: the evasive scenario (the motorcycle's lane invasion: reaction time);
- **passing**: the corrective road in clear weather with the truck and no oncoming traffic (lane-change
  duration, time in the opposing lane);
- **gaps**: the same with a stream of oncoming cars at random headways (accepted / rejected passing gaps,
  Raff's critical gap).

and compares each statistic of :data:`sharedenv.drivers.human_stats.HUMAN_REFERENCES` with its band.

Surrogate drivers (a population with ``kind = "surrogate"`` entries, :mod:`sharedenv.drivers.population`) are
measured with the very same statistics, each only in the situations of the use case it was trained on (a
corrective surrogate: lane keeping, passing, gaps; an evasive one: the surprise). The gap statistics need the
driver's own gap decisions (the scripted driver's ``gap_log``): they are not measurable for a surrogate
(n = 0).
:func:`report_markdown` writes the table (statistic, human value and source, model value, n, band, pass/fail);
:func:`save_figures` the distributions. The paper's outcome tables are not a target of this comparison.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.drivers import human_stats as hs
from sharedenv.drivers.population import DriverParams, SurrogateSpec, load_population, make_driver
from sharedenv.drivers.scripted import ScriptedDriver, drive_episode

__all__ = ["ValidationConfig", "StatisticRow", "ValidationResult", "SITUATIONS", "run_validation",
           "report_markdown", "save_figures", "invasion_reaction_time"]

SITUATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "lane_keeping": ("corrective", {
        "duration": 60.0, "truck": {"enabled": False}, "oncoming": {"count": 0},
        "driver": {"visibility": [1000.0, 1000.0], "overtake_time": [0.0, 0.0]}}),
    "surprise": ("evasive", {}),
    "passing": ("corrective", {
        "duration": 50.0, "oncoming": {"count": 0}, "driver": {"visibility": [1000.0, 1000.0]}}),
    "gaps": ("corrective", {
        "duration": 60.0, "driver": {"visibility": [1000.0, 1000.0], "overtake_time": [8.0, 12.0]},
        "sensor_range": [1000.0, 1000.0],
        "oncoming": {"count": 6, "early_share": 0.0, "first_meet": [2.0, 20.0], "headway": [3.0, 22.0]}}),
}
"""Validation situation -> (use case, scenario overrides of the shipped scenario of that use case)."""

_WARMUP = 5.0
"""Seconds at the start of a lane-keeping episode left out of the statistics (initial transient) [s]."""
_REACTION_THRESHOLD = math.radians(2.0)
"""Smallest steering deflection that marks the response to the invasion [rad]; the threshold is the larger of
this and 3 standard deviations of the wheel angle in the 2 s before the invasion (the remnant's weaving)."""


@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """What the validation drives."""

    population: str = "default"
    """Population name or TOML path (agents/populations)."""
    episodes: int = 3
    """Episodes per driver and situation [-]."""
    seed: int = 2024
    """Seed of the episode seeds (SeedSequence([seed, situation, driver, episode]))."""
    action_mode: str = "angle+pedal"
    """Action mode of the drivers (the "+pedal" modes let them control their speed)."""
    drivers: int = 0
    """Use only the first n drivers (0: all)."""

    def __post_init__(self) -> None:
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"ValidationConfig.episodes = {self.episodes!r}; allowed an integer ≥ 1")
        if not isinstance(self.drivers, int) or self.drivers < 0:
            raise ValueError(f"ValidationConfig.drivers = {self.drivers!r}; allowed an integer ≥ 0")


@dataclasses.dataclass(frozen=True)
class StatisticRow:
    """One row of the report."""

    reference: hs.HumanReference
    model: float
    """The model's value (nan: not measurable, e.g. no event)."""
    n: int
    """Number of observations behind it."""

    @property
    def passed(self) -> bool:
        return math.isfinite(self.model) and self.reference.low <= self.model <= self.reference.high


@dataclasses.dataclass
class ValidationResult:
    """Rows plus the raw samples (for figures and tests)."""

    config: ValidationConfig
    rows: list[StatisticRow]
    samples: dict[str, list[float]]

    def row(self, key: str) -> StatisticRow:
        return next(r for r in self.rows if r.reference.key == key)


def _episode_seed(seed: int, situation: int, driver: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, situation, driver, episode]).generate_state(1)[0])


def _make_env(use_case: str, overrides: dict[str, Any], action_mode: str) -> Any:
    import gymnasium as gym

    import sharedenv  # noqa: F401  (registers the envs)
    from sharedenv.config import ENV_IDS

    return gym.make(ENV_IDS[use_case], arbitration="manual", action_mode=action_mode, scenario=overrides or None)




def _runs(values: Sequence[tuple[int, float]]) -> list[float]:
    """The first value of each decreasing run of (step, gap): one offered gap per oncoming vehicle."""
    out: list[float] = []
    prev = None
    for _, g in values:
        if prev is None or g > prev + 0.5:
            out.append(g)
        prev = g
    return out


def run_validation(config: ValidationConfig = ValidationConfig(),
                   progress: Callable[[str], None] | None = None) -> ValidationResult:
    """Drive the population through the validation situations and compute every statistic."""
    drivers = [d for d in load_population(config.population) if isinstance(d, (DriverParams, SurrogateSpec))]
    if not drivers:
        raise ValueError(f"{config.population}: no scripted or surrogate driver to validate")
    if config.drivers:
        drivers = drivers[:config.drivers]
    samples: dict[str, list[float]] = {k: [] for k in (
        "sdlp", "tlc_minima", "reversal_rate_3deg", "reaction_surprise", "lane_change_duration",
        "left_lane_time", "accepted_gaps", "rejected_gaps")}
    for si, (situation, (use_case, overrides)) in enumerate(SITUATIONS.items()):
        env = _make_env(use_case, overrides, config.action_mode)
        try:
            for di, params in enumerate(drivers):
                if isinstance(params, SurrogateSpec) and params.use_case not in ("", use_case):
                    continue
                for ep in range(config.episodes):
                    seed = _episode_seed(config.seed, si, di, ep)
                    log, agent = (_drive_surrogate(env, params, seed) if isinstance(params, SurrogateSpec)
                                  else drive_episode(env, params, seed))
                    _collect(situation, log, agent, env.unwrapped, samples)
                if progress:
                    progress(f"{situation}: {params.name} done")
        finally:
            env.close()
    rows = _rows(samples)
    return ValidationResult(config, rows, samples)


def _drive_surrogate(env: Any, spec: SurrogateSpec, seed: int) -> tuple[Any, None]:
    """One episode of a surrogate driver (deterministic policy); (log, None: no scripted agent)."""
    driver = make_driver(spec, env.unwrapped.action_mode)
    obs, _ = env.reset(seed=seed)
    driver.reset(seed)
    while True:
        action, _ = driver.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return env.unwrapped.episode_log, None


def invasion_reaction_time(t: Any, theta: Any, t_invasion: float) -> float:
    """Reaction time to the motorcycle's lane invasion [s] (the ``reaction_surprise`` statistic): from the
    invasion start ``t_invasion`` [s] to the first steering deflection ``theta`` [rad] toward the evasion (to
    the right) larger than max(2°, 3 sd of the wheel angle in the 2 s before); nan if there is none."""
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    before = (t >= t_invasion - 2.0) & (t < t_invasion)
    threshold = max(_REACTION_THRESHOLD, 3.0 * float(np.std(theta[before]))) if before.sum() > 2 else (
        _REACTION_THRESHOLD)
    return float(hs.reaction_time(t, theta, t_invasion, threshold, direction=-1))


def _collect(situation: str, log: Any, agent: ScriptedDriver | None, env: Any,
             samples: dict[str, list[float]]) -> None:
    dt = env.plant_config.rates.control_dt
    t = np.asarray(log["t"])
    e_y = np.asarray(log["e_y"])
    theta = np.asarray(log["steering_angle"])
    lane_width = env.world.road.lane_width
    if situation == "lane_keeping":
        keep = t >= _WARMUP
        samples["sdlp"].append(hs.sdlp(e_y[keep]))
        half_free = 0.5 * (lane_width - env.plant_config.vehicle.width)
        samples["tlc_minima"].extend(hs.tlc_minima(hs.time_to_line_crossing(e_y[keep], dt, half_free)).tolist())
        samples["reversal_rate_3deg"].append(hs.steering_reversal_rate(np.degrees(theta[keep]), dt, 3.0, 0.6))
    elif situation == "surprise":
        rt = invasion_reaction_time(t, theta, env.episode_spec.moto_invasion_time)
        if math.isfinite(rt):
            samples["reaction_surprise"].append(rt)
    elif situation == "passing":
        samples["lane_change_duration"].extend(hs.lane_change_durations(e_y, dt, lane_width))
        s = np.asarray(log["s"])
        truck = env.world.truck
        if truck is not None and s[-1] > truck.s:          # the pass was completed ahead of the truck
            samples["left_lane_time"].extend(hs.left_lane_times(e_y, dt, lane_width))
    elif situation == "gaps" and agent is not None:
        visible = [(k, g, acc) for k, g, vis, acc in agent.gap_log if vis]
        samples["accepted_gaps"].extend(g for _, g, acc in visible if acc)
        samples["rejected_gaps"].extend(_runs([(k, g) for k, g, acc in visible if not acc]))


def _median(x: Sequence[float]) -> float:
    return float(np.median(x)) if len(x) else math.nan


def _mean(x: Sequence[float]) -> float:
    return float(np.mean(x)) if len(x) else math.nan


def _rows(samples: dict[str, list[float]]) -> list[StatisticRow]:
    model = {
        "sdlp": (_mean(samples["sdlp"]), len(samples["sdlp"])),
        "tlc_min_median": (_median(samples["tlc_minima"]), len(samples["tlc_minima"])),
        "reaction_surprise": (_median(samples["reaction_surprise"]), len(samples["reaction_surprise"])),
        "lane_change_duration": (_mean(samples["lane_change_duration"]), len(samples["lane_change_duration"])),
        "accepted_gap_median": (_median(samples["accepted_gaps"]), len(samples["accepted_gaps"])),
        "rejected_gap_median": (_median(samples["rejected_gaps"]), len(samples["rejected_gaps"])),
        "critical_gap": (hs.critical_gap_raff(samples["accepted_gaps"], samples["rejected_gaps"]),
                         len(samples["accepted_gaps"]) + len(samples["rejected_gaps"])),
        "left_lane_time": (_mean(samples["left_lane_time"]), len(samples["left_lane_time"])),
        "reversal_rate_3deg": (_mean(samples["reversal_rate_3deg"]), len(samples["reversal_rate_3deg"])),
    }
    return [StatisticRow(ref, *model[ref.key]) for ref in hs.HUMAN_REFERENCES]


def _fmt(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.3g}"


def report_markdown(result: ValidationResult, command: str = "sharedenv validate-drivers") -> str:
    """The validation table as Markdown (every statistic with its source, model value, band, pass/fail)."""
    c = result.config
    n_pass = sum(r.passed for r in result.rows)
    lines = [
        "# Driver validation: scripted population vs published human data", "",
        f"Command: `{command}`  ", f"Population `{c.population}`, {c.episodes} episode(s) per driver and "
        f"situation, seed {c.seed}, action mode `{c.action_mode}`, arbitration `manual` (no automation).", "",
        f"**{n_pass} of {len(result.rows)} statistics inside their band.** Quality: *read* = the number was "
        "read in the source; *recalled* = as commonly cited, to check against the original table.", "",
        "| statistic | human value | source | quality | model | n | band | result |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result.rows:
        ref = r.reference
        lines.append(f"| {ref.statistic} | {ref.value} | {ref.source} | {ref.quality} | {_fmt(r.model)} | {r.n} | "
                     f"[{ref.low:g}, {ref.high:g}] | {'pass' if r.passed else 'FAIL'} |")
    lines += ["", "![distributions of the model statistics with the published bands shaded, n per panel]"
              "(driver-validation.png)"]
    lines += ["", "How each model statistic is computed:", ""]
    lines += [f"- **{r.reference.key}**: {r.reference.note}" for r in result.rows]
    lines += ["", "Situations (scenario overrides of the shipped scenarios):", ""]
    lines += [f"- `{name}`: `{uc}` with `{ov}`" for name, (uc, ov) in SITUATIONS.items()]
    lines += ["", "The paper's Table 3-4 outcomes (crashes, near misses) are not part of this comparison: they "
              "are outcomes of the study, reported beside the model's by the study report, never a target."]
    return "\n".join(lines) + "\n"


def save_figures(result: ValidationResult, out_dir: Path) -> list[Path]:
    """Histograms of the sampled statistics with the published band shaded; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    panels = [("sdlp", "sdlp", "SDLP per episode [m]"),
              ("tlc_minima", "tlc_min_median", "TLC minima [s]"),
              ("reaction_surprise", "reaction_surprise", "reaction time to the invasion [s]"),
              ("lane_change_duration", "lane_change_duration", "lane-change duration [s]"),
              ("left_lane_time", "left_lane_time", "time in the opposing lane per pass [s]"),
              ("reversal_rate_3deg", "reversal_rate_3deg", "reversal rate (3°, 0.6 Hz) [1/min]")]
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    for ax, (sample, key, label) in zip(axes.flat, panels, strict=False):
        data = result.samples[sample]
        ref = result.row(key).reference
        ax.axvspan(ref.low, ref.high, color="tab:green", alpha=0.15, label="published band")
        ax.legend(fontsize=7, loc="upper right")
        if data:
            ax.hist(np.clip(data, 0, None), bins=20, color="tab:blue", alpha=0.8)
        ax.set_xlabel(label)
        ax.set_ylabel("count")
        ax.set_title(f"n = {len(data)}", fontsize=9)
    ax = axes.flat[6]
    acc, rej = result.samples["accepted_gaps"], result.samples["rejected_gaps"]
    bins = np.linspace(0, 40, 21)
    if acc:
        ax.hist(acc, bins=bins, alpha=0.6, label=f"accepted (n = {len(acc)})")
    if rej:
        ax.hist(rej, bins=bins, alpha=0.6, label=f"rejected (n = {len(rej)})")
    crit = result.row("critical_gap")
    if math.isfinite(crit.model):
        ax.axvline(crit.model, color="k", ls="--", label=f"Raff critical gap {crit.model:.1f} s")
    ax.set_xlabel("passing gap: time to meet the oncoming car [s]")
    ax.set_ylabel("count")
    ax.legend(fontsize=7)
    ax = axes.flat[7]
    names = [r.reference.key for r in result.rows]
    colors = ["tab:green" if r.passed else "tab:red" for r in result.rows]
    pos = [(r.model - r.reference.low) / (r.reference.high - r.reference.low) if math.isfinite(r.model) else -0.2
           for r in result.rows]
    ax.axvspan(0, 1, color="tab:green", alpha=0.1, label="band")
    ax.scatter(np.clip(pos, -0.5, 1.5), range(len(names)), c=colors, zorder=3)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_xlim(-0.6, 1.6)
    ax.set_xlabel("position in the band (0 = low, 1 = high)")
    fig.suptitle(f"Scripted population `{result.config.population}` vs published human data (manual driving)")
    fig.tight_layout()
    path = out_dir / "driver-validation.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
