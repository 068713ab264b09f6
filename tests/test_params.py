"""Parameter sets: validation names the field and value; TOML overrides; unknown keys fail."""

import dataclasses

import pytest

from pneuarm.params import (
    ActuatorParams,
    CylinderParams,
    GasParams,
    TestbedParams,
    ValveParams,
)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: CylinderParams(bore_m=-0.02), r"cylinder.bore_m = -0.02"),
        (lambda: CylinderParams(p_supply_pa=9e4), r"cylinder.p_supply_pa = 90000.0: must exceed"),
        (lambda: CylinderParams(dead_volume_cap_m3=0.0), r"cylinder.dead_volume_cap_m3 = 0.0: must be >"),
        (lambda: CylinderParams(rod_m=0.05), r"cylinder.rod_m = 0.05: must be smaller"),
        (lambda: ValveParams(u_offset_v=11.0), r"valve.u_offset_v = 11.0: must be <= 10.0"),
        (lambda: ValveParams(u_max_v=12.0), r"valve.u_max_v = 12.0"),
        (lambda: ValveParams(model="spool"), r"valve.model = 'spool': must be one of"),
        (lambda: GasParams(k=float("nan")), r"gas.k = nan: must be finite"),
        (lambda: TestbedParams(moving_mass_kg="heavy"), r"testbed.moving_mass_kg = 'heavy': must be a number"),
    ],
)
def test_invalid_values_name_field_and_value(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_toml_overrides_and_unknown_keys(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("moving_mass_kg = 2.5\n[actuator.cylinder]\nbore_m = 0.02\n")
    p = TestbedParams.from_toml(f)
    assert p.moving_mass_kg == 2.5 and p.actuator.cylinder.bore_m == 0.02
    assert p.actuator.valve == ValveParams()  # untouched defaults
    f.write_text("[actuator.cylinder]\nboer_m = 0.02\n")
    with pytest.raises(ValueError, match="unknown parameter 'testbed.actuator.cylinder.boer_m'"):
        TestbedParams.from_toml(f)
    f.write_text("[actuator.cylinder]\nbore_m = -1.0\n")
    with pytest.raises(ValueError, match="bore_m = -1.0"):
        TestbedParams.from_toml(f)
    with pytest.raises(ValueError, match="cannot read parameter file"):
        TestbedParams.from_toml(tmp_path / "missing.toml")


def test_every_parameter_has_unit_and_source_and_assumed_ones_say_why():
    from pneuarm.plants.scenario import plant_parts
    from pneuarm.scenarios.overrides import part_keys

    for part in plant_parts().values():
        keys = part_keys(part)
        assert keys
        for pname, key in keys.items():
            unit, source = key.unit, key.doc
            assert unit, pname
            assert source, pname
            if "assumed" in source:
                assert len(source.split("assumed", 1)[1]) > 10, f"{pname}: assumed without reasoning"


def test_parameter_sets_are_frozen():
    p = ActuatorParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.cylinder.bore_m = 0.1  # type: ignore[misc]
    assert p.cylinder.area_cap_m2 > p.cylinder.area_rod_m2 > 0


def test_docs_parameter_table_is_current():
    """docs/parameters.md is generated from the parameter sets (one source of truth)."""
    from pathlib import Path

    from pneuarm.scenarios.overrides import parameters_markdown

    doc = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"
    assert doc.read_text().strip() == parameters_markdown().strip(), \
        "regenerate: pneuarm params --markdown > docs/parameters.md"
