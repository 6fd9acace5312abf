"""Questionnaires of the driver study: Van der Laan acceptance scale and the paper's ad-hoc items (Sec. VI).

Van der Laan, Heino & de Waard (1997), Transp. Res. C 5(1):1-10. Nine 5-point items, each a pair of adjectives
(left – right)::

    1 useful – useless                 2 pleasant – unpleasant      3 bad – good (mirrored)
    4 nice – annoying                  5 effective – superfluous    6 irritating – likeable (mirrored)
    7 assisting – worthless            8 undesirable – desirable (mirrored)
    9 raising alertness – sleep-inducing

Coding: the box ticked, 1 (left) … 5 (right), becomes +2 … −2 (``3 - x``); items 3, 6, 8 are mirrored
(``x - 3``), so +2 is always the positive adjective. Usefulness = mean of items 1, 3, 5, 7, 9; satisfying =
mean of items 2, 4, 6, 8 (both in [−2, 2]). Cronbach's α per subscale (reliable when > 0.65).

Ad-hoc items (9-point, 1 = "not appropriate at all" … 9 = "very appropriate"): ``adhoc1`` sensation of motion
in the simulator, ``adhoc2`` realism of the simulation, ``adhoc3`` appropriateness of the system's
intervention, ``adhoc4`` interaction through forces on the steering wheel (Figs. 14, 18, 19).

CSV format (UTF-8, comma separated, header row; one row per participant × condition)::

    participant,condition,vdl1,vdl2,vdl3,vdl4,vdl5,vdl6,vdl7,vdl8,vdl9,adhoc1,adhoc2,adhoc3,adhoc4
    P1,manual,2,2,4,2,2,4,2,4,3,7,6,5,6

``participant`` and ``condition`` are non-empty strings; ``vdl1``–``vdl9`` integers 1–5 (the box ticked,
left = 1, *not* the coded value); the ``adhoc1``–``adhoc4`` columns are optional as a group, integers 1–9.
Other columns are ignored. A (participant, condition) pair may occur once. Any bad cell raises
:class:`QuestionnaireError` naming the file, the row (1 = first data row, with its line number) and the
column.
Example: ``examples/questionnaire_example.csv`` (fictitious answers).

Condition comparison: a paired exact Wilcoxon signed-rank test per participant
(:func:`sharedenv.study.stats.paired_wilcoxon`) for usefulness, satisfying and each ad-hoc item, with Holm's
adjustment across them; participants missing one of the two conditions are left out.

CLI: ``sharedenv questionnaire responses.csv [--out DIR] [--conditions A,B]`` prints the scores table and the
tests and writes ``acceptance.png`` (usefulness × satisfying, Figs. 13, 17), ``adhoc.png`` and
``questionnaire.json`` into DIR (default: the CSV's folder).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.files import read_text
from sharedenv.study.figures import pyplot, save_png
from sharedenv.study.stats import TestResult, paired_wilcoxon, with_holm

__all__ = [
    "VDL_ITEMS", "VDL_MIRRORED", "USEFULNESS_ITEMS", "SATISFYING_ITEMS", "ADHOC_ITEMS",
    "VDL_ADJECTIVES", "CSV_COLUMNS", "QuestionnaireError", "Response", "ConditionScores", "read_responses",
    "append_response", "code_vdl", "score_vdl",
    "cronbach_alpha", "score", "compare", "plot_acceptance", "plot_adhoc", "write_questionnaire_report",
]

VDL_ITEMS = 9
VDL_MIRRORED = (3, 6, 8)
USEFULNESS_ITEMS = (1, 3, 5, 7, 9)
SATISFYING_ITEMS = (2, 4, 6, 8)
ADHOC_ITEMS: dict[str, str] = {
    "adhoc1": "sensation of motion",
    "adhoc2": "realism of the simulation",
    "adhoc3": "appropriateness of the intervention",
    "adhoc4": "steering-wheel force interaction",
}
VDL_ADJECTIVES: tuple[tuple[str, str], ...] = (
    ("useful", "useless"), ("pleasant", "unpleasant"), ("bad", "good"), ("nice", "annoying"),
    ("effective", "superfluous"), ("irritating", "likeable"), ("assisting", "worthless"),
    ("undesirable", "desirable"), ("raising alertness", "sleep-inducing"),
)
"""The nine adjective pairs (left, right) in the order of the form; box 1 is next to the left adjective."""
_VDL_COLS = tuple(f"vdl{i}" for i in range(1, VDL_ITEMS + 1))
CSV_COLUMNS: tuple[str, ...] = ("participant", "condition", *_VDL_COLS, *ADHOC_ITEMS)
"""Header of the responses CSV that :func:`append_response` writes."""


class QuestionnaireError(ValueError):
    """A responses file is malformed; the message names the file, the row and the column."""


@dataclasses.dataclass(frozen=True)
class Response:
    """One participant's answers for one condition (raw boxes: vdl 1-5, adhoc 1-9)."""

    participant: str
    condition: str
    vdl: tuple[int, ...]
    adhoc: tuple[int, ...] | None = None

    @property
    def usefulness(self) -> float:
        return score_vdl(self.vdl)[0]

    @property
    def satisfying(self) -> float:
        return score_vdl(self.vdl)[1]


def _cell(path: str, row: int, line: int, col: str, raw: str | None, low: int, high: int) -> int:
    where = f"{path}: row {row} (line {line}), column {col!r}"
    if raw is None or raw.strip() == "":
        raise QuestionnaireError(f"{where}: missing value (expected an integer {low}-{high})")
    try:
        value = int(raw.strip())
    except ValueError:
        raise QuestionnaireError(f"{where}: {raw!r} is not an integer (expected {low}-{high})") from None
    if not low <= value <= high:
        raise QuestionnaireError(f"{where}: {value} is out of range {low}-{high}")
    return value


def read_responses(path: str | Path) -> list[Response]:
    """Read and validate a responses CSV (format in the module docstring)."""
    name = str(path)
    text = read_text(path, QuestionnaireError, "responses CSV")
    reader = csv.DictReader(text.splitlines())
    try:
        header = [h.strip() for h in (reader.fieldnames or [])]
    except csv.Error as exc:
        raise QuestionnaireError(f"{name}: header is not valid CSV ({exc})") from None
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise QuestionnaireError(f"{name}: header repeats column(s) {repeated}; each column once")
    reader.fieldnames = header
    missing = [c for c in ("participant", "condition", *_VDL_COLS) if c not in header]
    if missing:
        raise QuestionnaireError(f"{name}: header is missing column(s) {missing}")
    adhoc_cols = [c for c in ADHOC_ITEMS if c in header]
    if adhoc_cols and len(adhoc_cols) != len(ADHOC_ITEMS):
        absent = [c for c in ADHOC_ITEMS if c not in header]
        raise QuestionnaireError(f"{name}: ad-hoc columns are all or none; missing {absent}")
    out: list[Response] = []
    seen: dict[tuple[str, str], int] = {}
    try:
        for row_no, rec in enumerate(reader, start=1):
            line = reader.line_num
            if None in rec:
                raise QuestionnaireError(f"{name}: row {row_no} (line {line}): more cells than header columns")
            ids = []
            for col in ("participant", "condition"):
                v = (rec.get(col) or "").strip()
                if not v:
                    raise QuestionnaireError(f"{name}: row {row_no} (line {line}), column {col!r}: missing value")
                ids.append(v)
            key = (ids[0], ids[1])
            if key in seen:
                raise QuestionnaireError(f"{name}: row {row_no} (line {line}), column 'condition': participant "
                                         f"{key[0]!r} already answered condition {key[1]!r} in row {seen[key]}")
            seen[key] = row_no
            vdl = tuple(_cell(name, row_no, line, c, rec.get(c), 1, 5) for c in _VDL_COLS)
            adhoc = tuple(_cell(name, row_no, line, c, rec.get(c), 1, 9) for c in adhoc_cols) or None
            out.append(Response(key[0], key[1], vdl, adhoc))
    except csv.Error as exc:
        raise QuestionnaireError(f"{name}: line {reader.line_num}: not valid CSV ({exc})") from None
    if not out:
        raise QuestionnaireError(f"{name}: no data rows")
    return out


def append_response(path: str | Path, response: Response) -> None:
    """Append one answer sheet (Van der Laan and ad-hoc items) to a responses CSV (header :data:`CSV_COLUMNS`
    written when the file is new).

    The file is rewritten atomically with the new row, so an interruption leaves either the old or the new
    file; :func:`read_responses` reads it back (and rejects a second row of the same participant × condition).
    """
    from sharedenv.files import write_atomic

    if len(response.vdl) != VDL_ITEMS or not all(isinstance(v, int) and 1 <= v <= 5 for v in response.vdl):
        raise QuestionnaireError(f"{path}: Van der Laan answers {response.vdl!r}; expected {VDL_ITEMS} "
                                 "integers 1-5")
    if response.adhoc is None or len(response.adhoc) != len(ADHOC_ITEMS) or not all(
            isinstance(v, int) and 1 <= v <= 9 for v in response.adhoc):
        raise QuestionnaireError(f"{path}: ad-hoc answers {response.adhoc!r}; expected {len(ADHOC_ITEMS)} "
                                 "integers 1-9")
    path = Path(path)
    text = path.read_text(encoding="utf-8") if path.is_file() else ",".join(CSV_COLUMNS) + "\n"
    if not text.endswith("\n"):
        text += "\n"
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([response.participant, response.condition,
                                                   *map(str, response.vdl), *map(str, response.adhoc)])
    write_atomic(path, text + buf.getvalue())


def code_vdl(vdl: Sequence[int]) -> np.ndarray:
    """Raw boxes 1..5 -> coded +2..−2 with items 3, 6, 8 mirrored (9 floats)."""
    x = np.asarray(vdl, dtype=float)
    if x.shape != (VDL_ITEMS,):
        raise ValueError(f"expected {VDL_ITEMS} Van der Laan items, got {x.shape}")
    coded = 3.0 - x
    mirrored = [i - 1 for i in VDL_MIRRORED]
    coded[mirrored] = -coded[mirrored]
    return coded


def score_vdl(vdl: Sequence[int]) -> tuple[float, float]:
    """(usefulness, satisfying) of one answer sheet, each in [−2, 2]."""
    c = code_vdl(vdl)
    return (float(c[[i - 1 for i in USEFULNESS_ITEMS]].mean()),
            float(c[[i - 1 for i in SATISFYING_ITEMS]].mean()))


def cronbach_alpha(items: np.ndarray) -> float | None:
    """Cronbach's α of a (respondents × items) matrix (sample variances); None if < 2 respondents or items,
    or if the total score does not vary."""
    x = np.asarray(items, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 2:
        return None
    total_var = float(x.sum(axis=1).var(ddof=1))
    if total_var == 0.0:
        return None
    k = x.shape[1]
    return k / (k - 1) * (1.0 - float(x.var(axis=0, ddof=1).sum()) / total_var)


@dataclasses.dataclass(frozen=True)
class ConditionScores:
    """Scores of one condition over its participants."""

    condition: str
    participants: tuple[str, ...]
    usefulness: tuple[float, ...]
    satisfying: tuple[float, ...]
    alpha_usefulness: float | None
    alpha_satisfying: float | None
    adhoc: tuple[tuple[int, ...], ...] | None
    """Per participant, the 4 ad-hoc answers (None when the file has no ad-hoc columns)."""

    def summary(self) -> dict[str, Any]:
        """Means, SDs, α and ad-hoc means (JSON-safe)."""
        def sd(v: Sequence[float]) -> float | None:
            return float(np.std(v, ddof=1)) if len(v) > 1 else None

        d: dict[str, Any] = {
            "n": len(self.participants),
            "usefulness_mean": float(np.mean(self.usefulness)), "usefulness_sd": sd(self.usefulness),
            "satisfying_mean": float(np.mean(self.satisfying)), "satisfying_sd": sd(self.satisfying),
            "alpha_usefulness": self.alpha_usefulness, "alpha_satisfying": self.alpha_satisfying,
        }
        if self.adhoc is not None:
            a = np.asarray(self.adhoc, dtype=float)
            for j, col in enumerate(ADHOC_ITEMS):
                d[f"{col}_mean"] = float(a[:, j].mean())
        return d


def _conditions(responses: Sequence[Response]) -> list[str]:
    return list(dict.fromkeys(r.condition for r in responses))


def score(responses: Sequence[Response]) -> dict[str, ConditionScores]:
    """Per condition (in order of first appearance): subscale scores per participant and α per subscale."""
    out: dict[str, ConditionScores] = {}
    for cond in _conditions(responses):
        rs = [r for r in responses if r.condition == cond]
        coded = np.array([code_vdl(r.vdl) for r in rs])
        out[cond] = ConditionScores(
            condition=cond, participants=tuple(r.participant for r in rs),
            usefulness=tuple(r.usefulness for r in rs), satisfying=tuple(r.satisfying for r in rs),
            alpha_usefulness=cronbach_alpha(coded[:, [i - 1 for i in USEFULNESS_ITEMS]]),
            alpha_satisfying=cronbach_alpha(coded[:, [i - 1 for i in SATISFYING_ITEMS]]),
            adhoc=tuple(r.adhoc for r in rs) if all(r.adhoc is not None for r in rs) else None,  # type: ignore
        )
    return out


def compare(responses: Sequence[Response], a: str, b: str) -> dict[str, TestResult]:
    """Paired Wilcoxon (b vs a, per participant): usefulness, satisfying, each ad-hoc item; Holm-adjusted."""
    by = {(r.participant, r.condition): r for r in responses}
    if a == b:
        raise QuestionnaireError(f"conditions: {a!r} named twice; compare two different conditions")
    for cond in (a, b):
        if cond not in {r.condition for r in responses}:
            raise QuestionnaireError(f"condition {cond!r} not in the responses ({_conditions(responses)})")
    both = [p for p in dict.fromkeys(r.participant for r in responses) if (p, a) in by and (p, b) in by]
    ra, rb = [by[(p, a)] for p in both], [by[(p, b)] for p in both]
    tests = {
        "usefulness": paired_wilcoxon([r.usefulness for r in ra], [r.usefulness for r in rb]),
        "satisfying": paired_wilcoxon([r.satisfying for r in ra], [r.satisfying for r in rb]),
    }
    if all(r.adhoc is not None for r in ra + rb):
        for j, col in enumerate(ADHOC_ITEMS):
            tests[col] = paired_wilcoxon([r.adhoc[j] for r in ra], [r.adhoc[j] for r in rb])  # type: ignore
    return with_holm(tests)


def plot_acceptance(scores: dict[str, ConditionScores], path: str | Path,
                    title: str = "User acceptance") -> Path:
    """Usefulness (y) × satisfying (x) plane, participants as dots, condition means ± SD (Figs. 13, 17)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 5.0), dpi=100)
    for k, (cond, s) in enumerate(scores.items()):
        color = f"C{k}"
        ax.scatter(s.satisfying, s.usefulness, color=color, alpha=0.35, s=18)
        sd_x = float(np.std(s.satisfying, ddof=1)) if len(s.satisfying) > 1 else 0.0
        sd_y = float(np.std(s.usefulness, ddof=1)) if len(s.usefulness) > 1 else 0.0
        ax.errorbar(np.mean(s.satisfying), np.mean(s.usefulness), xerr=sd_x, yerr=sd_y, fmt="o", color=color,
                    ms=8, capsize=4, label=f"{cond} (n={len(s.participants)})")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set(xlim=(-2, 2), ylim=(-2, 2), xlabel="satisfying", ylabel="usefulness", title=title, aspect="equal")
    ax.legend(loc="lower left", fontsize=8)
    return save_png(fig, path)


def plot_adhoc(scores: dict[str, ConditionScores], path: str | Path, title: str = "Ad-hoc items") -> Path:
    """Mean ± SD of the four 9-point ad-hoc items per condition (Figs. 14, 18, 19)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=100)
    conds = [c for c, s in scores.items() if s.adhoc is not None]
    width = 0.8 / max(1, len(conds))
    x = np.arange(len(ADHOC_ITEMS))
    for k, cond in enumerate(conds):
        a = np.asarray(scores[cond].adhoc, dtype=float)
        sd = a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(len(ADHOC_ITEMS))
        ax.bar(x + (k - (len(conds) - 1) / 2) * width, a.mean(axis=0), width, yerr=sd, capsize=3,
               color=f"C{k}", label=cond)
    ax.set_xticks(x, [f"{c}\n{d}" for c, d in ADHOC_ITEMS.items()], fontsize=7)
    ax.set(ylim=(0, 9.5), ylabel="rating (1 = not appropriate at all, 9 = very appropriate)", title=title)
    if conds:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)


def _fmt(v: float | None, digits: int = 2) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def format_table(scores: dict[str, ConditionScores], tests: dict[str, TestResult] | None = None) -> str:
    """Plain-text table of the scores (and the tests)."""
    lines = [f"{'condition':<16}{'n':>4}{'usefulness':>14}{'satisfying':>14}{'α_use':>8}{'α_sat':>8}"]
    for cond, s in scores.items():
        d = s.summary()
        lines.append(f"{cond:<16}{d['n']:>4}"
                     f"{_fmt(d['usefulness_mean']):>7} ±{_fmt(d['usefulness_sd']):>5}"
                     f"{_fmt(d['satisfying_mean']):>7} ±{_fmt(d['satisfying_sd']):>5}"
                     f"{_fmt(d['alpha_usefulness']):>8}{_fmt(d['alpha_satisfying']):>8}")
        if s.adhoc is not None:
            lines.append(" " * 20 + "ad-hoc means: " + ", ".join(
                f"{col} {_fmt(d[f'{col}_mean'], 1)}" for col in ADHOC_ITEMS))
    if tests:
        lines.append("")
        lines.append(f"{'paired Wilcoxon':<16}{'n':>4}{'p':>9}{'p_holm':>9}{'r_rb':>8}  note")
        for name, t in tests.items():
            lines.append(f"{name:<16}{t.n:>4}{_fmt(t.p_value, 4):>9}{_fmt(t.p_holm, 4):>9}"
                         f"{_fmt(t.effect_size):>8}  {t.note}")
    return "\n".join(lines)


def write_questionnaire_report(responses: Sequence[Response], out: str | Path,
                               pair: Sequence[str] | None = None) -> dict[str, Any]:
    """Score, test (``pair``: the two conditions compared, default the first two) and write acceptance.png,
    adhoc.png (when there are ad-hoc answers) and questionnaire.json into ``out``.

    Returns {"scores", "tests", "pair", "paths"}.
    """
    import json

    from sharedenv.files import write_atomic

    scores = score(responses)
    conds = list(scores)
    pair = list(pair) if pair else conds[:2]
    if len(pair) != 2:
        raise QuestionnaireError(f"conditions to compare: expected two names A,B; got {pair!r}")
    tests = compare(responses, pair[0], pair[1]) if len(conds) >= 2 else {}
    out = Path(out)
    paths = {"acceptance": plot_acceptance(scores, out / "acceptance.png")}
    if any(s.adhoc is not None for s in scores.values()):
        paths["adhoc"] = plot_adhoc(scores, out / "adhoc.png")
    doc = {"conditions": {c: s.summary() for c, s in scores.items()},
           "tests": {"compared": pair if tests else None, **{k: t.as_dict() for k, t in tests.items()}}}
    paths["questionnaire"] = out / "questionnaire.json"
    write_atomic(paths["questionnaire"], json.dumps(doc, sort_keys=True, indent=2) + "\n")
    return {"scores": scores, "tests": tests, "pair": pair, "paths": paths}
