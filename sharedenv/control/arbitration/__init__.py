"""Tactical level: arbitration of the haptic authority λ and the NMPC's lateral bounds (paper Sec. IV).

Every control period (50 ms) the env builds an :class:`ArbitrationContext` and calls ``decide``; the returned
:class:`ArbitrationDecision` carries the authority λ [N·m] (the NMPC's torque bound |T_mpc| ≤ λ and stiffness
Ṫ_mpc = λ·ΔT_mpc, Sec. III), per-stage lateral-error bounds for the N+1 NMPC stages and a mode label for logs.

Variants (select by name with :func:`make_arbitration`):

- ``"manual"`` — :class:`ManualArbitration`: λ = 0, mode "manual" (no steering support; evasive baseline).
- ``"baseline"`` — :class:`BaselineArbitration`: the paper's corrective baseline, lane centring with a
  moderate constant λ that yields (λ = 0, mode "manual") when the driver initiates an overtake and resumes
  once the car is back in the right lane; never raises λ (no corrective support).
- ``"fixed"`` / ``"fixed:4"`` — :class:`FixedAuthority`: constant λ, mode "assist".
- ``"fuzzy"`` / ``"fuzzy:mamdani"`` — :class:`FuzzyArbitration`: the corrective fuzzy inference system
  (Sec. IV.A, Figs. 5-6), three inputs (e_y, ė_y, DTC to the oncoming vehicle), one output λ ≤ 8 N·m.
- ``"rules"`` — :class:`RulesArbitration`: the evasive rules, eq. (20)-(21).
- ``"learned:<name>"`` — :class:`LearnedArbitration`: a trained MLP tactical level (``learned``), a shipped
  name (agents/arbitration) or a path, loaded by :mod:`sharedenv.control.learned_io` (needs torch).
- any object with ``reset()`` and ``decide(ctx)`` (the :class:`Arbitration` protocol).

Pure and deterministic: numpy only, no gymnasium / highway-env import; only :class:`BaselineArbitration` keeps
state (its yield flag, cleared by ``reset``).
"""

from __future__ import annotations

from sharedenv.config import USE_CASES
from sharedenv.control.arbitration.base import (
    DEFAULT_BOUNDS,
    MODES,
    Arbitration,
    ArbitrationContext,
    ArbitrationDecision,
    _use_case_bounds,
)
from sharedenv.control.arbitration.fuzzy import (
    FuzzyArbitration,
    FuzzyConfig,
    fuzzy_authority,
    fuzzy_config_from_mapping,
)
from sharedenv.control.arbitration.learned import LearnedArbitration, LearnedLimits
from sharedenv.control.arbitration.rules import RulesArbitration, RulesConfig, rules_bounds, stage_distances
from sharedenv.control.arbitration.simple import BaselineArbitration, BaselineConfig, FixedAuthority, ManualArbitration

__all__ = [
    "MODES", "USE_CASES", "DEFAULT_BOUNDS", "ArbitrationContext", "ArbitrationDecision", "Arbitration",
    "FuzzyConfig", "RulesConfig", "BaselineConfig", "ManualArbitration", "FixedAuthority", "BaselineArbitration",
    "FuzzyArbitration", "RulesArbitration", "fuzzy_authority", "fuzzy_config_from_mapping", "rules_bounds",
    "stage_distances", "make_arbitration", "VARIANTS", "LearnedArbitration", "LearnedLimits",
]


VARIANTS: tuple[str, ...] = ("manual", "baseline", "fixed", "fuzzy", "rules")


def make_arbitration(spec: str | Arbitration, use_case: str, horizon: int = 30) -> Arbitration:
    """Build an arbitration from a name or validate a user object.

    Args:
        spec: "manual", "baseline", "fixed" (λ = 4 N·m) or "fixed:<λ>", "fuzzy" or "fuzzy:mamdani",
            "rules", "learned:<name or path>", or an object with callable ``reset()`` and ``decide(ctx)``
            (returned as is).
        use_case: "corrective" or "evasive": the default bounds of manual / fixed / baseline (Table 1).
        horizon: NMPC horizon N (checked; contexts carry it for the bound arrays).

    Raises:
        TypeError: ``spec`` is neither a string nor an object implementing :class:`Arbitration`.
        ValueError: unknown name, bad parameter, unknown use case or horizon (a learned arbitration that cannot
            be loaded: :class:`~sharedenv.validation.ConfigError`, a ValueError).
    """
    _use_case_bounds(use_case)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon = {horizon!r}: expected an integer ≥ 1")
    if not isinstance(spec, str):
        reset, decide = getattr(spec, "reset", None), getattr(spec, "decide", None)
        if not (callable(reset) and callable(decide)):
            raise TypeError(f"arbitration {spec!r} ({type(spec).__name__}) does not implement the "
                            "Arbitration protocol: it needs callable reset() and "
                            "decide(ctx: ArbitrationContext) -> "
                            f"ArbitrationDecision; or pass a name, one of {VARIANTS}")
        return spec
    name, _, arg = spec.strip().partition(":")
    name = name.strip().lower()
    arg = arg.strip()
    if name == "fixed":
        if not arg:
            return FixedAuthority(use_case=use_case)
        try:
            value = float(arg)
        except ValueError:
            raise ValueError(f"arbitration {spec!r}: 'fixed:<λ>' needs a number [N·m], "
                             f"got {arg!r}") from None
        return FixedAuthority(value, use_case=use_case)
    if name == "fuzzy":
        if arg not in ("", "sugeno", "mamdani"):
            raise ValueError(f"arbitration {spec!r}: method {arg!r}; "
                             "allowed 'fuzzy', 'fuzzy:sugeno', 'fuzzy:mamdani'")
        return FuzzyArbitration(FuzzyConfig(method=arg or "sugeno"))
    if name == "learned":
        if not arg:
            raise ValueError(f"arbitration {spec!r}: 'learned:<name>' needs a shipped name or a path")
        from sharedenv.control.learned_io import load_learned

        return load_learned(arg, use_case)
    if arg:
        raise ValueError(f"arbitration {spec!r}: {name!r} takes no parameter")
    if name == "manual":
        return ManualArbitration(use_case)
    if name == "baseline":
        return BaselineArbitration(use_case=use_case)
    if name == "rules":
        return RulesArbitration()
    raise ValueError(f"unknown arbitration {spec!r}; allowed one of {VARIANTS} "
                     "(or 'fixed:<λ>', 'fuzzy:mamdani', 'learned:<name>') or an object implementing the "
                     "Arbitration protocol")
