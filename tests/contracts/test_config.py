"""Configuration dataclasses: validation errors name the field/key (and the file), TOML round trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from sharedenv import VehicleParams as TopLevelVehicleParams
from sharedenv.config import (
    ArmParams,
    ConfigError,
    EpsParams,
    PidGains,
    PlantConfig,
    RateParams,
    VehicleParams,
    from_mapping,
    load_toml,
    to_mapping,
)


def test_table2_defaults_and_top_level_export() -> None:
    v = TopLevelVehicleParams()
    assert (v.m, v.Iz, v.lf, v.lr, v.Cf, v.Cr, v.kr, v.J, v.b) == (1650.0, 3234.0, 1.40, 1.65, 94e3, 118e3, 8.77,
                                                                   0.1, 0.65)
    assert RateParams().substeps == 50
    assert EpsParams().column_torque_max > 10.0  # the paper's > 10 N·m requirement


def test_negative_mass_names_field() -> None:
    with pytest.raises(ConfigError, match=r"VehicleParams\.m = -1650.0.*allowed \[500.0, 5000.0\]"):
        VehicleParams(m=-1650.0)
    with pytest.raises(ConfigError, match=r"VehicleParams\.m"):
        dataclasses.replace(VehicleParams(), m=0.0)


def test_non_integer_rate_ratio_names_fields() -> None:
    with pytest.raises(ConfigError, match=r"RateParams\.control_dt = 0\.0505.*integer multiple.*physics_dt"):
        RateParams(control_dt=0.0505)
    assert RateParams(physics_dt=0.0005, control_dt=0.05).substeps == 100


@pytest.mark.parametrize(("cls", "kwargs", "field"), [
    (PidGains, {"kp": -1.0}, "PidGains.kp"),
    (PidGains, {"d_filter": 0.0}, "PidGains.d_filter"),
    (PidGains, {"emf_feedforward": 2.0}, "PidGains.emf_feedforward"),
    (EpsParams, {"i_max": 0.0}, "EpsParams.i_max"),
    (ArmParams, {"K_arm": -5.0}, "ArmParams.K_arm"),
    (VehicleParams, {"tyre": "pacejka"}, "VehicleParams.tyre"),
    (VehicleParams, {"Cf": float("nan")}, "VehicleParams.Cf"),
])
def test_range_errors_name_field(cls: type, kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        cls(**kwargs)


def test_unknown_toml_key_names_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "plant.toml"
    path.write_text("[vehicle]\nm = 1500.0\nmass_typo = 3.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_toml(PlantConfig, path)
    assert str(path) in str(err.value) and "mass_typo" in str(err.value) and "vehicle" in str(err.value)


def test_toml_bad_value_names_file_and_field(tmp_path: Path) -> None:
    path = tmp_path / "rates.toml"
    path.write_text("[rates]\ncontrol_dt = 0.0123\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="rates.toml.*control_dt"):
        load_toml(PlantConfig, path)
    path.write_text("[vehicle]\nm = \"heavy\"\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"rates\.toml\.vehicle\.m"):
        load_toml(PlantConfig, path)


def test_toml_round_trip(tmp_path: Path) -> None:
    cfg = PlantConfig(vehicle=VehicleParams(m=1400.0, tyre="fiala", mu=0.4), pid=PidGains(kp=0.02))
    assert from_mapping(PlantConfig, to_mapping(cfg)) == cfg
    path = tmp_path / "p.toml"
    path.write_text("[vehicle]\nm = 1400\n", encoding="utf-8")
    loaded = load_toml(PlantConfig, path, overrides={"pid": {"kp": 0.02}})
    assert loaded.vehicle.m == 1400.0 and isinstance(loaded.vehicle.m, float) and loaded.pid.kp == 0.02


def test_missing_file_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="nope.toml"):
        load_toml(PlantConfig, tmp_path / "nope.toml")
