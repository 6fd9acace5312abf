"""Loading surrogate zips: the safe loader never unpickles, foreign SB3 zips need an explicit opt-in."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402

from sharedenv.drivers.surrogate import SurrogateDriver, UntrustedSurrogateError, load_policy  # noqa: E402
from sharedenv.drivers.wrappers import OBS_SCALE  # noqa: E402
from sharedenv.observation import OBS_SIZE  # noqa: E402


class Payload:
    """Unpickling this writes the marker file: the proof that a loader ran code from the zip."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def _meta(**extra: Any) -> dict[str, Any]:
    return {"format": 2, "algo": "ppo", "use_case": "corrective", "action_mode": "angle", "reaction_time": 0.1,
            "control_dt": 0.05, "obs_scale": [float(x) for x in OBS_SCALE],
            "policy": {"class": "ActorCriticPolicy", "net_arch": [8], "log_std_init": -1.0}, **extra}


def _state_dict() -> dict[str, torch.Tensor]:
    import gymnasium as gym
    from stable_baselines3.common.policies import ActorCriticPolicy

    torch.manual_seed(0)
    policy = ActorCriticPolicy(gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32),
                               gym.spaces.Box(-1.0, 1.0, (1,), np.float32), lambda _: 0.0,
                               net_arch={"pi": [8], "vf": [8]}, log_std_init=-1.0)
    return dict(policy.state_dict())


def _zip(path: Path, members: dict[str, bytes | str]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _weights(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _sb3_data_with_payload(marker: Path) -> str:
    """An SB3 ``data`` member whose serialized observation space is a code payload."""
    import cloudpickle

    blob = base64.b64encode(cloudpickle.dumps(Payload(marker))).decode()
    return json.dumps({"observation_space": {":type:": "<class 'gymnasium.spaces.box.Box'>",
                                             ":serialized:": blob}})


def test_safe_loader_drives_without_running_a_payload_in_the_data_member(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    state = _state_dict()
    path = _zip(tmp_path / "s.zip", {"data": _sb3_data_with_payload(marker), "policy.pth": _weights(state),
                                     "sharedenv.json": json.dumps(_meta())})
    driver = SurrogateDriver.load(path)
    driver.reset(0)
    action, _ = driver.predict(np.ones(OBS_SIZE, np.float32), deterministic=True)
    assert not marker.exists()
    assert action.shape == (1,) and np.isfinite(action).all()
    # the rebuilt network is the stored one: its first layer holds the stored weights
    loaded = driver.model.state_dict()
    for key, value in state.items():
        torch.testing.assert_close(loaded[key], value, rtol=0, atol=0)


def test_a_pickled_payload_in_the_weights_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = _zip(tmp_path / "s.zip", {"policy.pth": _weights({"w": Payload(marker)}),
                                     "sharedenv.json": json.dumps(_meta())})
    with pytest.raises(UntrustedSurrogateError, match=r"s\.zip: policy\.pth is not a plain tensor state dict"):
        SurrogateDriver.load(path)
    assert not marker.exists()


@pytest.mark.parametrize(("change", "match"), [
    ({"algo": "dqn"}, r"algo = 'dqn'"),
    ({"action_mode": "wheel"}, r"action_mode = 'wheel'"),
    ({"reaction_time": -1}, r"reaction_time = -1"),
    ({"obs_scale": [1.0] * 3}, r"obs_scale"),
    ({"undelayed": [4, 28]}, r"undelayed = \[4, 28\]"),
    ({"undelayed": "4"}, r"undelayed"),
    ({"policy": {"class": "ActorCriticPolicy", "net_arch": [10**6]}}, r"net_arch"),
    ({"policy": {"class": "os.system", "net_arch": [8]}}, r"class 'ActorCriticPolicy'"),
])
def test_bad_metadata_names_file_and_field(tmp_path: Path, change: dict[str, Any], match: str) -> None:
    path = _zip(tmp_path / "s.zip", {"policy.pth": _weights(_state_dict()),
                                     "sharedenv.json": json.dumps(_meta(**change))})
    with pytest.raises(ValueError, match=match):
        SurrogateDriver.load(path)


def test_weights_that_do_not_fit_the_stored_architecture(tmp_path: Path) -> None:
    meta = _meta(policy={"class": "ActorCriticPolicy", "net_arch": [16], "log_std_init": -1.0})
    path = _zip(tmp_path / "s.zip", {"policy.pth": _weights(_state_dict()), "sharedenv.json": json.dumps(meta)})
    with pytest.raises(ValueError, match=r"does not fit the architecture"):
        load_policy(path, meta)


def test_not_a_zip_and_not_json(tmp_path: Path) -> None:
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"junk\.zip: not a readable zip"):
        SurrogateDriver.load(junk)
    path = _zip(tmp_path / "s.zip", {"policy.pth": b"", "sharedenv.json": "{oops"})
    with pytest.raises(ValueError, match=r"sharedenv\.json is not valid JSON"):
        SurrogateDriver.load(path)


def test_foreign_sb3_zip_needs_trust_and_trust_really_unpickles(tmp_path: Path) -> None:
    """A plain SB3 zip is refused by default (the payload does not run); trusted=True hands it to SB3, which
    unpickles its data member: the documented risk of the opt-in."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    class Box(gym.Env[np.ndarray, np.ndarray]):
        observation_space = gym.spaces.Box(-1.0, 1.0, (OBS_SIZE,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    foreign = tmp_path / "foreign.zip"
    PPO("MlpPolicy", Box(), n_steps=8, batch_size=8, device="cpu", policy_kwargs={"net_arch": [8]}).save(foreign)
    marker = tmp_path / "pwned"
    with zipfile.ZipFile(foreign) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    data = json.loads(members["data"])
    data["payload"] = json.loads(_sb3_data_with_payload(marker))["observation_space"]
    members["data"] = json.dumps(data).encode()
    hostile = _zip(tmp_path / "hostile.zip", members)
    for path in (foreign, hostile):
        with pytest.raises(UntrustedSurrogateError, match=r"trusted=True"):
            SurrogateDriver.load(path)
    assert not marker.exists()
    driver = SurrogateDriver.load(foreign, trusted=True)
    driver.reset(0)
    assert driver.predict(np.zeros(OBS_SIZE, np.float32), deterministic=True)[0].shape == (1,)
    assert driver.metadata["foreign"] is True and driver.action_mode == "angle"
    with contextlib.suppress(Exception):        # whatever SB3 makes of the rest: the payload has run by then
        SurrogateDriver.load(hostile, trusted=True)
    assert marker.read_text() == "ran"
