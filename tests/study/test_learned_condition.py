"""A shipped learned arbitration as a study condition: byte-identical kpis.json for 1 and 2 workers; resume keys."""

from __future__ import annotations

import dataclasses

import pytest

from sharedenv.study.digest import _fingerprint, code_digest
from sharedenv.study.jobs import StudyConfig, StudyConfigError, make_jobs
from sharedenv.study.run import run_study

COND = ("baseline", "shared", "learned:evasive-ppo")


def _config(out, workers):
    return StudyConfig(use_case="evasive", n_drivers=2, n_events=1, conditions=COND, workers=workers, out=str(out),
                       overrides={"duration": 12.0})


@pytest.mark.slow
def test_learned_condition_kpis_are_byte_identical_across_worker_counts(tmp_path):
    one = run_study(_config(tmp_path / "one", 1), progress=False)
    two = run_study(_config(tmp_path / "two", 2), progress=False)
    assert one.episodes_run == two.episodes_run == 6
    reference = (tmp_path / "one" / "kpis.json").read_bytes()
    assert (tmp_path / "two" / "kpis.json").read_bytes() == reference
    assert b"learned:evasive-ppo" in reference


def test_learned_condition_validation_and_weights_in_the_fingerprint(tmp_path):
    with pytest.raises(StudyConfigError, match="learned:<name>"):
        StudyConfig(use_case="evasive", conditions=("baseline", "learned:nope"), out=str(tmp_path))
    with pytest.raises(StudyConfigError, match="use_case"):        # a corrective policy in an evasive study
        StudyConfig(use_case="evasive", conditions=("learned:corrective-ppo",), out=str(tmp_path))
    cfg = _config(tmp_path, 1)
    job = next(j for j in make_jobs(cfg) if j.condition == "learned:evasive-ppo")
    sc = cfg.scenario_config()
    fp = _fingerprint(job, "evasive", sc, cfg.action_mode, code_digest())
    other = dataclasses.replace(job, arbitration="learned:corrective-ppo")
    assert _fingerprint(other, "evasive", sc, cfg.action_mode, code_digest()) != fp
