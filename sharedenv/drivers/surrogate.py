"""RL surrogate drivers: a trained stable-baselines3 policy (``sharedenv train``) wrapped as a driver.

:meth:`SurrogateDriver.load` takes a shipped name (``"corrective-ppo"`` -> ``agents/surrogates/corrective-ppo.zip``
inside the package data) or a path to a zip written by ``sharedenv train``. The driver reproduces the training
percept exactly: it delays the raw env observation by the reaction time stored in the zip (the same
:class:`~sharedenv.drivers.wrappers.ObservationDelay` as the training wrapper) and divides it by the stored
observation scales, then asks the policy. It drives a raw env (no wrappers needed):

    driver = SurrogateDriver.load("corrective-ppo")
    env = gym.make("sharedenv/Corrective-v1", arbitration="manual", action_mode=driver.action_mode)
    obs, _ = env.reset(seed=0); driver.reset(0)
    action, _ = driver.predict(obs, deterministic=True)

Safe loading (the default). An SB3 zip's ``data`` member holds cloudpickled objects (spaces, schedules,
classes) and its ``.pth`` members are torch pickles: unpickling either can run arbitrary code. The safe loader
reads neither pickle: it takes the policy's architecture from the zip's ``sharedenv.json`` (plain JSON,
validated: algorithm, action mode, layer widths, reaction time, observation scales), rebuilds the observation
and action spaces and the policy network from it, and loads ``policy.pth`` with ``torch.load(...,
weights_only=True)`` (tensors only: a pickle that asks for anything else is refused). Shipped and
self-trained surrogates load this way. A foreign SB3 zip (no sharedenv metadata, or one whose weights are not a
plain state dict) needs ``trusted=True`` (CLI ``--trust``), which hands the zip to SB3's own loader and so runs
whatever it contains: only for files whose origin you trust.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
import zlib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sharedenv.config import ACTION_MODES
from sharedenv.drivers.base import BaseDriver, action_dim
from sharedenv.drivers.wrappers import CONTROL_DT, ObservationDelay, delay_steps
from sharedenv.files import is_explicit_path
from sharedenv.observation import OBS_SIZE

__all__ = ["SurrogateDriver", "UntrustedSurrogateError", "surrogate_dir", "surrogate_names", "read_metadata",
           "resolve", "load_policy"]

_METADATA = "sharedenv.json"   # = sharedenv.drivers.train.METADATA_NAME (kept here: train imports gymnasium/SB3)
_WEIGHTS = "policy.pth"
_MAX_MEMBER = 64 * 2**20
"""Largest zip member the loader decompresses [bytes] (a shipped surrogate is tens of kB)."""
_POLICY_CLASSES = {"ppo": "ActorCriticPolicy", "sac": "SACPolicy"}


class UntrustedSurrogateError(ValueError):
    """The zip can only be loaded by unpickling it (SB3's loader): pass ``trusted=True`` / ``--trust``."""


def surrogate_dir() -> Path:
    """The shipped surrogates' folder (``agents/surrogates`` in the package data)."""
    return Path(str(resources.files("sharedenv") / "_data" / "agents" / "surrogates"))


def surrogate_names() -> list[str]:
    """Names of the shipped surrogates (zip stems), sorted."""
    folder = surrogate_dir()
    return sorted(p.stem for p in folder.glob("*.zip")) if folder.is_dir() else []


def _member(zf: zipfile.ZipFile, path: str | Path, name: str) -> bytes:
    try:
        info = zf.getinfo(name)
    except KeyError:
        raise ValueError(f"{path}: no member {name!r}") from None
    if info.file_size > _MAX_MEMBER:
        raise ValueError(f"{path}: member {name!r} is {info.file_size} bytes (allowed ≤ {_MAX_MEMBER})")
    try:
        return zf.read(info)
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error, NotImplementedError) as exc:  # a damaged archive
        raise ValueError(f"{path}: member {name!r} cannot be read ({type(exc).__name__}: {exc})") from None


def _open_zip(path: str | Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{path}: not a readable zip file ({exc})") from None


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The ``sharedenv.json`` member of a surrogate zip (JSON only, never unpickled); ValueError if the zip
    has none or it is not a JSON object."""
    with _open_zip(path) as zf:
        if _METADATA not in zf.namelist():
            raise UntrustedSurrogateError(
                f"{path}: not a sharedenv surrogate (no {_METADATA}; save it with `sharedenv train`): loading a "
                "foreign SB3 zip unpickles it; pass trusted=True (CLI --trust) if you trust its origin")
        try:
            meta = json.loads(_member(zf, path, _METADATA).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: {_METADATA} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: {_METADATA} must hold a JSON object, got {type(meta).__name__}")
    return meta


def _check_metadata(path: str | Path, meta: dict[str, Any], need_policy: bool) -> None:
    """ValueError naming the file and the field when the metadata cannot describe a driver."""
    def bad(field: str, allowed: str) -> ValueError:
        return ValueError(f"{path}: {_METADATA} {field} = {meta.get(field)!r}; allowed {allowed}")

    if meta.get("algo") not in _POLICY_CLASSES:
        raise bad("algo", f"one of {sorted(_POLICY_CLASSES)}")
    if meta.get("action_mode", "angle") not in ACTION_MODES:
        raise bad("action_mode", f"one of {list(ACTION_MODES)}")
    rt = meta.get("reaction_time", 0.0)
    if isinstance(rt, bool) or not isinstance(rt, (int, float)) or not 0.0 <= rt <= 3.0:
        raise bad("reaction_time", "a number in [0, 3] s")
    dt = meta.get("control_dt", CONTROL_DT)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0.001 <= dt <= 1.0:
        raise bad("control_dt", "a number in [0.001, 1] s")
    undelayed = meta.get("undelayed", [])
    if (not isinstance(undelayed, list) or len(undelayed) > OBS_SIZE or any(
            isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < OBS_SIZE for i in undelayed)):
        raise bad("undelayed", f"a list of observation indices in [0, {OBS_SIZE - 1}]")
    scale = meta.get("obs_scale")
    if (not isinstance(scale, list) or len(scale) != OBS_SIZE or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0 for x in scale)):
        raise bad("obs_scale", f"a list of {OBS_SIZE} finite numbers > 0")
    if not need_policy:
        return
    pol = meta.get("policy")
    if not isinstance(pol, dict):
        raise UntrustedSurrogateError(
            f"{path}: {_METADATA} has no 'policy' entry (a zip from an older sharedenv or from SB3 itself): "
            "loading it would unpickle its contents; retrain it with `sharedenv train`, or pass trusted=True "
            "(CLI --trust) if you trust its origin")
    if pol.get("class") != _POLICY_CLASSES[meta["algo"]]:
        raise bad("policy", f"class {_POLICY_CLASSES[meta['algo']]!r} for algo {meta['algo']!r}")
    arch = pol.get("net_arch")
    if (not isinstance(arch, list) or not arch or len(arch) > 16 or any(
            isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= 4096 for w in arch)):
        raise bad("policy", "net_arch = 1 to 16 layer widths in [1, 4096]")
    lsi = pol.get("log_std_init", 0.0)
    if isinstance(lsi, bool) or not isinstance(lsi, (int, float)) or not -20.0 <= lsi <= 5.0:
        raise bad("policy", "log_std_init in [-20, 5]")


def load_policy(path: str | Path, meta: dict[str, Any]) -> Any:
    """The policy network of a sharedenv surrogate zip, rebuilt from ``meta`` and loaded with
    ``torch.load(weights_only=True)``: nothing in the zip is unpickled (module docstring).

    Raises:
        ValueError: bad metadata, or weights that do not fit the architecture.
        UntrustedSurrogateError: the weights are not a plain tensor state dict.
    """
    import gymnasium as gym
    import torch

    _check_metadata(path, meta, need_policy=True)
    pol = meta["policy"]
    obs_space = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (action_dim(str(meta.get("action_mode", "angle"))),), np.float32)
    arch = [int(w) for w in pol["net_arch"]]
    if meta["algo"] == "ppo":
        from stable_baselines3.common.policies import ActorCriticPolicy

        policy: Any = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, net_arch={"pi": arch, "vf": arch},
                                        log_std_init=float(pol.get("log_std_init", 0.0)))
    else:
        from stable_baselines3.sac.policies import SACPolicy

        policy = SACPolicy(obs_space, act_space, lambda _: 0.0, net_arch=arch)
    with _open_zip(path) as zf:
        raw = _member(zf, path, _WEIGHTS)
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001  (torch raises UnpicklingError, RuntimeError, ...)
        raise UntrustedSurrogateError(f"{path}: {_WEIGHTS} is not a plain tensor state dict ({type(exc).__name__}: "
                                      f"{str(exc).splitlines()[0] if str(exc) else ''}); refusing to unpickle it "
                                      "(trusted=True / --trust loads it with SB3 if you trust its origin)"
                                      ) from None
    if not isinstance(state, dict):
        raise ValueError(f"{path}: {_WEIGHTS} holds a {type(state).__name__}, expected a state dict")
    try:
        policy.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(f"{path}: {_WEIGHTS} does not fit the architecture in {_METADATA}: "
                         f"{str(exc).splitlines()[0]}") from None
    policy.set_training_mode(False)
    return policy


def _load_trusted(path: Path, meta: dict[str, Any] | None) -> tuple[Any, dict[str, Any]]:
    """SB3's own loader (unpickles the zip: only with trusted=True). A zip without sharedenv metadata gets the
    training defaults (action mode "angle", reaction time 0.2 s, the fixed observation scales)."""
    from stable_baselines3 import PPO, SAC

    from sharedenv.drivers.wrappers import OBS_SCALE

    if meta is None:
        import torch

        with _open_zip(path) as zf:
            keys = torch.load(io.BytesIO(_member(zf, path, _WEIGHTS)), map_location="cpu", weights_only=True)
        algo = "sac" if any(str(k).startswith("actor.") for k in keys) else "ppo"
        meta = {"algo": algo, "action_mode": "angle", "reaction_time": 0.2, "control_dt": CONTROL_DT,
                "obs_scale": [float(x) for x in OBS_SCALE], "foreign": True}
    _check_metadata(path, meta, need_policy=False)
    algos: dict[str, Any] = {"ppo": PPO, "sac": SAC}
    model = algos[meta["algo"]].load(path, device="cpu")
    return model.policy, meta


def resolve(name_or_path: str | Path) -> Path:
    """The zip of a shipped surrogate name or a path (FileNotFoundError naming the shipped ones).

    A name without a folder separator or suffix is a shipped name, so a file in the current folder never
    shadows a shipped surrogate (:func:`sharedenv.files.is_explicit_path`); ``./corrective-ppo.zip`` is a path.
    """
    if is_explicit_path(name_or_path):
        path = Path(name_or_path)
        if path.is_file():
            return path
    else:
        entry = surrogate_dir() / f"{name_or_path}.zip"
        if entry.is_file():
            return entry
    raise FileNotFoundError(f"surrogate {str(name_or_path)!r}: no such file and no shipped surrogate of that name; "
                            f"shipped: {surrogate_names()}")


class SurrogateDriver(BaseDriver):
    """A trained SB3 policy as a :class:`~sharedenv.drivers.base.Driver` (sees the raw env observation).

    Attributes:
        model: the policy (an SB3 policy network, or any object with ``predict(obs, deterministic=...)``).
        metadata: the training metadata (algo, use case, scenario, arbitration, reaction time, command, ...).
        reaction_time: the observation delay [s] (default: the training one).
    """

    def __init__(self, model: Any, metadata: dict[str, Any], reaction_time: float | None = None,
                 name: str = "surrogate") -> None:
        super().__init__(str(metadata.get("action_mode", "angle")))
        self.model = model
        self.metadata = metadata
        self.name = name
        self.reaction_time = float(metadata.get("reaction_time", 0.0) if reaction_time is None else reaction_time)
        self._scale = np.asarray(metadata["obs_scale"], dtype=np.float32)
        self._delay = ObservationDelay(delay_steps(self.reaction_time, float(metadata.get("control_dt", CONTROL_DT))),
                                       tuple(int(i) for i in metadata.get("undelayed", [])))
        self._fresh = True

    @classmethod
    def load(cls, name_or_path: str | Path, reaction_time: float | None = None, *,
             trusted: bool = False) -> SurrogateDriver:
        """Load a shipped surrogate by name (e.g. ``"corrective-ppo"``) or a zip by path, without unpickling
        anything (module docstring).

        Args:
            name_or_path: a zip written by ``sharedenv train``, or the stem of a shipped one.
            reaction_time: override the training reaction time [s] (the policy was trained with the stored one).
            trusted: allow SB3's own loader (it unpickles the zip, which can run code from it) for zips the safe
                loader cannot read: foreign SB3 zips, zips of older sharedenv versions.

        Raises:
            FileNotFoundError: neither a file nor a shipped name. ValueError: not a zip, bad metadata, weights
            that do not fit. UntrustedSurrogateError: only SB3's unpickling loader can read it and ``trusted``
            is False.
        """
        if not isinstance(trusted, bool):
            raise TypeError(f"trusted = {trusted!r}; expected True or False")
        path = resolve(name_or_path)
        try:
            meta: dict[str, Any] | None = read_metadata(path)
        except UntrustedSurrogateError:
            if not trusted:
                raise
            meta = None
        if meta is not None:
            try:
                return cls(load_policy(path, meta), meta, reaction_time=reaction_time, name=path.stem)
            except UntrustedSurrogateError:
                if not trusted:
                    raise
        policy, meta = _load_trusted(path, meta)
        return cls(policy, meta, reaction_time=reaction_time, name=path.stem)

    def reset(self, seed: int | None = None) -> None:
        """New episode: empty the delay line; a seed also seeds torch (stochastic ``predict`` samples from it)."""
        self._seed = seed
        self._fresh = True
        if seed is not None:
            import torch

            torch.manual_seed(seed)

    def act(self, obs: np.ndarray, deterministic: bool) -> float | tuple[float, float]:
        obs32 = obs.astype(np.float32)
        if self._fresh:
            seen = self._delay.reset(obs32)
            self._fresh = False
        else:
            seen = self._delay.push(obs32)
        action, _ = self.model.predict(seen / self._scale, deterministic=deterministic)
        flat = np.asarray(action).reshape(-1)
        if self.action_dim == 2:          # a policy trained in a "+pedal" mode: (steering, pedal)
            return float(flat[0]), float(flat[1])
        return float(flat[0])
