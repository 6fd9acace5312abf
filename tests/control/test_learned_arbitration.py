"""The learned arbitration: its hard limits (property), the numpy actor against torch, safe loading, the names."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sharedenv.config import ConfigError, NmpcConfig
from sharedenv.control.arbitration import ArbitrationContext, make_arbitration
from sharedenv.control.arbitration.fuzzy import FuzzyConfig
from sharedenv.control.arbitration.learned import (
    FEATURES,
    LearnedArbitration,
    LearnedLimits,
    MlpPolicy,
    default_limits,
)
from sharedenv.control.arbitration.rules import RulesConfig
from sharedenv.control.learned_io import learned_dir, load_learned, save_learned

H = 30
ANY = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


def _ctx(t: float = 0.0, ego=None, others=()) -> ArbitrationContext:
    return ArbitrationContext(t=t, e_y=0.3, e_y_rate=0.1, dtc_oncoming=math.inf, rel_speed_oncoming=0.0,
                              torque_driver=1.0, ego_prediction=ego, others_prediction=others, horizon=H)


def test_default_limits_are_the_hand_written_variants():
    c, e = default_limits("corrective"), default_limits("evasive")
    assert c.authority_max == FuzzyConfig().authority_max == 8.0 and not c.bound_action
    assert (c.ey_lower, c.ey_upper_max) == (FuzzyConfig().ey_lower, FuzzyConfig().ey_upper)
    r = RulesConfig()
    assert e.authority_max == r.authority_risk == NmpcConfig().authority_max == 12.0 and e.bound_action
    assert (e.ey_lower, e.ey_upper_min, e.ey_upper_max) == (r.ey_lower, r.ey_upper_risk, r.ey_upper_safe)
    assert c.authority_rate_max * c.dt == pytest.approx(5.0)     # the NMPC's 100 N·m/s over 50 ms
    with pytest.raises(ConfigError, match="ey_lower < ey_upper_min"):
        LearnedLimits(ey_lower=1.0, ey_upper_min=0.5, ey_upper_max=2.0)
    assert LearnedLimits(authority_rate_max=math.inf).apply([1.0], 0.0)[0] == 8.0       # the switch: no rate limit
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError, match="authority_rate_max"):
            LearnedLimits(authority_rate_max=bad)


@settings(max_examples=200, deadline=None)
@given(use_case=st.sampled_from(["corrective", "evasive"]),
       actions=st.lists(st.tuples(ANY, ANY), min_size=1, max_size=40))
def test_no_action_sequence_exceeds_the_hard_limits(use_case, actions):
    arb = LearnedArbitration(use_case)
    lim = arb.limits
    prev = 0.0
    for a0, a1 in actions:
        arb.command([a0, a1][: 1 + lim.bound_action])
        d = arb.decide(_ctx())
        assert 0.0 <= d.authority <= lim.authority_max
        assert abs(d.authority - prev) <= lim.authority_rate_max * lim.dt + 1e-9
        assert d.ey_lower.shape == d.ey_upper.shape == (H + 1,)
        assert (d.ey_lower == lim.ey_lower).all()
        assert (lim.ey_upper_min <= d.ey_upper).all() and (d.ey_upper <= lim.ey_upper_max).all()
        assert (d.ey_lower < d.ey_upper).all()          # the NMPC's corridor rule: never inconsistent
        prev = d.authority


@settings(max_examples=50, deadline=None)
@given(a=st.floats(-1.0, 1.0), prev=st.floats(0.0, 8.0))
def test_the_mapping_is_linear_then_rate_limited(a, prev):
    lim = default_limits("corrective")
    lam, upper = lim.apply([a], prev)
    target = 0.5 * (a + 1.0) * 8.0
    assert lam == pytest.approx(min(max(target, prev - 5.0), prev + 5.0))
    assert upper == 5.0


def test_bad_actions_and_a_missing_policy_raise():
    arb = LearnedArbitration("evasive")
    with pytest.raises(RuntimeError, match="no policy and no command"):
        arb.decide(_ctx())
    for bad in ([0.0], [0.0, float("nan")], [0.0, 0.0, 0.0]):
        arb.command(bad)
        with pytest.raises(ValueError, match="finite number"):
            arb.decide(_ctx())


def test_features_see_the_predictions_and_the_sensed_range_only():
    arb = LearnedArbitration("evasive")
    ego = np.zeros((H + 1, 2))
    ego[:, 0] = np.arange(H + 1) * 1.0
    moto = np.stack([100.0 - np.arange(H + 1) * 3.0, np.full(H + 1, 0.5)], axis=1)
    x = arb.observe(_ctx(ego=ego, others=(moto,)))
    assert x.shape == (len(FEATURES),)
    f = dict(zip(FEATURES, x * np.array([3.5, 1, 400, 1, 50, 10, 12, 5, 3.5, 3.5, 3.5, 200, 1.5, 3.5]), strict=True))
    d = np.hypot(moto[:, 0] - ego[:, 0], moto[:, 1])
    assert f["other_distance_min"] == pytest.approx(d.min())
    assert f["other_time_min"] == pytest.approx(int(np.argmin(d)) * 0.05)
    assert f["other_lateral_min"] == pytest.approx(0.5)
    assert f["dtc_oncoming"] == pytest.approx(400.0) and f["oncoming_sensed"] == 0.0
    assert f["ey_upper_prev"] == pytest.approx(1.5) and f["authority_prev"] == 0.0


def _state_dict(n_out: int, seed: int = 0):
    torch = pytest.importorskip("torch")
    g = torch.Generator().manual_seed(seed)
    sizes = [len(FEATURES), 8, 8]
    sd = {}
    for i in range(2):
        sd[f"mlp_extractor.policy_net.{2 * i}.weight"] = torch.randn(sizes[i + 1], sizes[i], generator=g)
        sd[f"mlp_extractor.policy_net.{2 * i}.bias"] = torch.randn(sizes[i + 1], generator=g)
    sd["action_net.weight"] = torch.randn(n_out, 8, generator=g)
    sd["action_net.bias"] = torch.randn(n_out, generator=g)
    sd["value_net.weight"] = torch.randn(1, 8, generator=g)       # not stored: the study needs the actor only
    return sd


def test_numpy_actor_equals_the_torch_mlp():
    torch = pytest.importorskip("torch")
    sd = _state_dict(2)
    net = torch.nn.Sequential(torch.nn.Linear(14, 8), torch.nn.Tanh(), torch.nn.Linear(8, 8), torch.nn.Tanh(),
                              torch.nn.Linear(8, 2)).double()
    with torch.no_grad():
        for (lin, i) in ((net[0], 0), (net[2], 2)):
            lin.weight.copy_(sd[f"mlp_extractor.policy_net.{i}.weight"])
            lin.bias.copy_(sd[f"mlp_extractor.policy_net.{i}.bias"])
        net[4].weight.copy_(sd["action_net.weight"])
        net[4].bias.copy_(sd["action_net.bias"])
    x = np.random.default_rng(1).uniform(-2, 2, 14)
    expected = net(torch.tensor(x)).detach().numpy()
    np.testing.assert_allclose(MlpPolicy.from_state_dict(sd)(x), expected, rtol=1e-12, atol=1e-12)


def test_save_load_round_trip_and_mismatches(tmp_path):
    sd = _state_dict(2)
    save_learned(tmp_path / "e", sd, "evasive", default_limits("evasive"), {"command": "x"})
    arb = load_learned(tmp_path / "e", "evasive")
    assert arb.policy is not None and arb.policy.sizes == (14, 8, 8, 2)
    assert make_arbitration(f"learned:{tmp_path / 'e'}", "evasive").policy.sizes == (14, 8, 8, 2)
    meta = json.loads((tmp_path / "e.json").read_text())
    assert "value_net.weight" not in str(meta) and meta["command"] == "x"
    with pytest.raises(ConfigError, match="use_case"):
        load_learned(tmp_path / "e", "corrective")
    with pytest.raises(ConfigError, match="no such name"):
        load_learned(tmp_path / "missing")
    with pytest.raises(ValueError, match="needs a shipped name"):
        make_arbitration("learned", "evasive")
    save_learned(tmp_path / "c", _state_dict(2), "corrective", default_limits("corrective"), {})
    with pytest.raises(ConfigError, match="outputs"):        # 2 outputs, the corrective limits need 1
        load_learned(tmp_path / "c")


class _Evil:
    def __reduce__(self):
        return (print, ("code ran",))


def test_a_pickle_with_code_is_refused(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    save_learned(tmp_path / "e", _state_dict(2), "evasive", default_limits("evasive"), {})
    torch.save({"action_net.weight": _Evil()}, tmp_path / "e.pt")     # a pickle that would run code
    assert b"print" in (tmp_path / "e.pt").read_bytes()
    with pytest.raises(ConfigError, match="not a tensor state_dict"):
        load_learned(tmp_path / "e")
    assert "code ran" not in capsys.readouterr().out


@pytest.mark.parametrize("name, use_case", [("corrective-ppo", "corrective"), ("evasive-ppo", "evasive")])
def test_shipped_learned_arbitrations_load_and_decide(name, use_case):
    assert (learned_dir() / f"{name}.json").is_file()
    arb = make_arbitration(f"learned:{name}", use_case)
    d = arb.decide(_ctx(ego=np.zeros((H + 1, 2))))
    assert 0.0 <= d.authority <= arb.limits.authority_max


@settings(max_examples=100, deadline=None)
@given(use_case=st.sampled_from(["corrective", "evasive"]), frac=st.floats(0.0, 1.0), risk=st.booleans(),
       prev=st.floats(0.0, 12.0))
def test_action_of_inverts_the_mapping(use_case, frac, risk, prev):
    from sharedenv.control.arbitration import ArbitrationDecision

    lim = default_limits(use_case)
    free = dataclasses.replace(lim, authority_rate_max=math.inf)
    lam = frac * lim.authority_max
    upper = np.full(H + 1, lim.ey_upper_max)
    if risk:
        upper[5:9] = lim.ey_upper_min + frac * (lim.ey_upper_max - lim.ey_upper_min)
    a = lim.action_of(ArbitrationDecision(lam, np.full(H + 1, lim.ey_lower), upper, "assist"))
    assert a.shape == (1 + lim.bound_action,) and (np.abs(a) <= 1.0).all()
    got_lam, got_upper = free.apply(a, prev)               # no rate limit: the targets themselves
    assert got_lam == pytest.approx(lam, abs=1e-9)
    assert got_upper == pytest.approx(float(upper.min()) if lim.bound_action else lim.ey_upper_max, abs=1e-9)
    lam_limited, _ = lim.apply(a, prev)                    # the rate limit acts after the mapping
    step_limited = min(max(lam, prev - 5.0), prev + 5.0)
    assert lam_limited == pytest.approx(min(max(step_limited, 0.0), lim.authority_max), abs=1e-9)


def test_the_rules_decisions_as_actions():
    from sharedenv.control.arbitration.rules import RulesArbitration

    lim, rules = default_limits("evasive"), RulesArbitration()
    ego = np.zeros((H + 1, 2))
    ego[:, 0] = np.arange(H + 1) * 1.5
    near = np.stack([60.0 - np.arange(H + 1) * 1.0, np.full(H + 1, 0.5)], axis=1)      # d(k) < 50 m later
    np.testing.assert_allclose(lim.action_of(rules.decide(_ctx(ego=ego, others=(near,)))), [1.0, -1.0])
    np.testing.assert_allclose(lim.action_of(rules.decide(_ctx(ego=ego))), [-0.5, 1.0])
    fuzzy = make_arbitration("fuzzy", "corrective")
    d = fuzzy.decide(_ctx())
    np.testing.assert_allclose(default_limits("corrective").action_of(d), [d.authority / 4.0 - 1.0])
