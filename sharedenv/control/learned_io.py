"""Stored learned arbitrations: a torch ``state_dict`` (``<name>.pt``) beside a JSON description (``<name>.json``).

The ``.pt`` holds the actor tensors of an SB3 ``MlpPolicy`` and is read with ``torch.load(weights_only=True)``:
tensors only, a file cannot run code. The ``.json`` holds the use case, the features and their scales, the
layer sizes, the hard limits (:class:`~sharedenv.control.arbitration.learned.LearnedLimits`) and the training
record (command, time, evaluation). Shipped ones live in ``agents/arbitration`` (found by name).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sharedenv.config import USE_CASES, ConfigError, from_mapping
from sharedenv.control.arbitration.learned import (
    FEATURE_SCALES,
    FEATURES,
    LearnedArbitration,
    LearnedLimits,
    MlpPolicy,
)
from sharedenv.files import write_atomic

__all__ = ["FORMAT", "learned_dir", "learned_digest", "save_learned", "load_learned"]

FORMAT = 1
"""Version of the stored JSON description."""


def learned_dir() -> Path:
    """The shipped learned arbitrations (agents/arbitration, through the package's _data symlink)."""
    return Path(str(importlib.resources.files("sharedenv") / "_data" / "agents" / "arbitration"))


def _paths(name_or_path: str | Path) -> tuple[Path, Path]:
    p = Path(name_or_path)
    if p.suffix in (".json", ".pt"):
        p = p.with_suffix("")
    if not p.with_suffix(".json").is_file():
        p = learned_dir() / str(name_or_path)
    return p.with_suffix(".json"), p.with_suffix(".pt")


def learned_digest(name_or_path: str | Path) -> str:
    """SHA-256 of a learned arbitration's two files (a study's stored episodes are reused only while it
    matches); "" when they do not exist."""
    h = hashlib.sha256()
    for path in _paths(name_or_path):
        if not path.is_file():
            return ""
        h.update(path.read_bytes())
    return h.hexdigest()


def save_learned(path: str | Path, state_dict: Mapping[str, Any], use_case: str, limits: LearnedLimits,
                 record: Mapping[str, Any]) -> tuple[Path, Path]:
    """Write ``<path>.pt`` (the actor tensors of an SB3 state_dict) and ``<path>.json`` (the description)."""
    import torch

    base = Path(path).with_suffix("")
    actor = {k: v.detach().cpu().clone() for k, v in state_dict.items()
             if k.startswith(("mlp_extractor.policy_net.", "action_net."))}
    policy = MlpPolicy.from_state_dict(actor)
    meta = {"format": FORMAT, "use_case": use_case, "features": list(FEATURES),
            "feature_scales": list(FEATURE_SCALES), "sizes": list(policy.sizes), "activation": "tanh",
            "limits": dataclasses.asdict(limits), **dict(record)}
    base.parent.mkdir(parents=True, exist_ok=True)
    pt = base.with_suffix(".pt")
    torch.save(actor, pt)
    js = base.with_suffix(".json")
    write_atomic(js, json.dumps(meta, indent=2, sort_keys=True, allow_nan=True) + "\n")
    return js, pt


def load_learned(name_or_path: str | Path, use_case: str | None = None) -> LearnedArbitration:
    """Load a learned arbitration: a shipped name (agents/arbitration/NAME.json + NAME.pt) or a path.

    The weights are read with ``torch.load(weights_only=True)`` (tensors only: a file cannot run code).

    Raises:
        ConfigError: missing files, a wrong format, features or use case (``use_case`` given), or weights
            that do not match the description.
    """
    js, pt = _paths(name_or_path)
    if not js.is_file() or not pt.is_file():
        shipped = sorted(p.stem for p in learned_dir().glob("*.json")) if learned_dir().is_dir() else []
        raise ConfigError(f"learned arbitration {str(name_or_path)!r}: no such name or <path>.json + <path>.pt; "
                          f"shipped: {shipped}")
    try:
        meta = json.loads(js.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{js}: invalid JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ConfigError(f"{js}: format {meta.get('format') if isinstance(meta, dict) else None!r}; "
                          f"expected {FORMAT}")
    if meta.get("features") != list(FEATURES) or meta.get("feature_scales") != list(FEATURE_SCALES):
        raise ConfigError(f"{js}: its features/scales differ from this version's {list(FEATURES)}")
    uc = meta.get("use_case")
    if uc not in USE_CASES or (use_case is not None and uc != use_case):
        raise ConfigError(f"{js}: use_case {uc!r}; expected {use_case or USE_CASES!r}")
    limits = from_mapping(LearnedLimits, meta.get("limits", {}), where=f"{js}: limits")
    import torch

    try:
        state = torch.load(pt, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 — any unreadable or unsafe file is a configuration error
        raise ConfigError(f"{pt}: not a tensor state_dict ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, Mapping):
        raise ConfigError(f"{pt}: expected a state_dict mapping")
    try:
        policy = MlpPolicy.from_state_dict(state)
        if list(policy.sizes) != meta.get("sizes"):
            raise ValueError(f"layer sizes {list(policy.sizes)} differ from the description's {meta.get('sizes')}")
        return LearnedArbitration(str(uc), policy, limits, name=js.stem)
    except ValueError as exc:
        raise ConfigError(f"{pt}: {exc}") from None
