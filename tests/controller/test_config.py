"""Controller profiles: the §8.2 defaults, field-by-field overrides, and refusals that name the field."""

from __future__ import annotations

from dataclasses import replace

import dataclasses

import pytest

from controller.config import PAPER_PROFILE, PROFILES_DIR, ControllerConfig, SafetyConfig, load_config

from contract.errors import ConfigError
from contract.settings import load_toml, parse_override


def test_paper_profile_is_the_section_8_2_parameter_set() -> None:
    c = load_config(PAPER_PROFILE)
    assert c.ts_s == 0.02
    assert c.level1.axes == ("roll", "pitch") and c.level1.ref_deg[:2] == (180.0, 0.0)
    assert c.level1.max_dev_deg[:2] == (1.0, 1.0) and c.level1.k[0] == 0.05 and c.level1.u_plus == 0.005
    assert c.level1.mu == (0.0, 0.0, 0.0) and c.level1.w == (1.0, 1.0, 1.0)
    assert (c.level2.f_l0_n, c.level2.f_gamma0_nm, c.level2.u_plus) == (2.0, 0.2, 0.05)
    assert c.level2.w == (5.0, 4.0) and c.level2.mu == (0.04, 0.02) and c.level2.k == (0.05, 0.05)
    assert (c.level3.k_v, c.level3.u_plus) == (5.0, 1.0)
    assert (c.level4.k_v, c.level4.k_p) == (3.0, 1.0)
    assert c.level4.q0_deg == (0.17, -67.15, -0.12, 124.73, 0.12, 32.32, 190.22)
    assert c.safety.tool_speed_max_mps == 0.25 and c.safety.force_limit_n == 40.0


def test_paper_profile_file_and_dataclass_defaults_agree() -> None:
    assert load_config(PAPER_PROFILE) == ControllerConfig()


def test_every_field_is_documented_in_the_source() -> None:
    import inspect

    import controller.config as module

    source = inspect.getsource(module)
    for section in dataclasses.fields(ControllerConfig):
        cls = section.type if isinstance(section.type, type) else getattr(module, str(section.type), None)
        fields = dataclasses.fields(cls) if cls is not None and dataclasses.is_dataclass(cls) else [section]
        # a field inherited from a base in another module (contract.limits.SafetyLimits) is documented there
        text = source if cls is None else source + "".join(
            inspect.getsource(base) for base in cls.__mro__[1:] if dataclasses.is_dataclass(base))
        for f in fields:
            line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"{f.name}:"))
            after = text.split(line, 1)[1].lstrip()
            assert after.startswith('"""'), f"{f.name} has no docstring"


def test_override_changes_one_field_and_keeps_the_rest() -> None:
    c = load_config(overrides={"level1.u_plus": 0.01, "level1.axes": ["roll"]})
    assert c.level1.u_plus == 0.01 and c.level1.axes == ("roll",)
    assert c.level1.k == ControllerConfig().level1.k and c.level2 == ControllerConfig().level2


def test_profile_file_overrides_only_what_it_names() -> None:
    c = load_config(PROFILES_DIR / "cell.toml")
    assert c.level3.u_plus == 0.01
    assert c.level1.u_plus == 0.05
    assert c.level2.k == (0.15, 0.15) and c.level2.u_plus == 0.03 and c.level3.centring_gain == 6.25 and c.level3.angle_damping == 0.0
    paper = ControllerConfig()
    assert replace(c.level2, k=paper.level2.k, u_plus=paper.level2.u_plus) == paper.level2 and c.level1.k == paper.level1.k


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"level2.f_l0_n": -1.0}, "level2.f_l0_n"),
        ({"level1.max_dev_deg": [1.0, 0.0, 1.0]}, "level1.max_dev_deg[1]"),
        ({"level1.axes": ["roll", "tilt"]}, "level1.axes"),
        ({"level1.k": [0.05, 0.05]}, "level1.k"),
        ({"safety.speed_ratio": 1.5}, "safety.speed_ratio"),
        ({"safety.push_return_s": -0.1}, "safety.push_return_s"),
        ({"safety.push_return_s": float("nan")}, "safety.push_return_s"),
        ({"level3.angle_damping": -1.0}, "level3.angle_damping"),
        ({"level3.angle_damping": float("nan")}, "level3.angle_damping"),
        ({"ts_s": 0.0}, "ts_s"),
        ({"level1.asg_window": 0}, "level1.asg_window"),
        ({"level4.q0_deg": [0.0] * 6}, "level4.q0_deg"),
        ({"guard.enabled": "yes"}, "guard.enabled"),
        ({"level2.w": [5.0, "four"]}, "level2.w[1]"),
        ({"level1.axes": ["roll", "yaw"]}, "level2.guide_yaw"),
        ({"level2.nonsense": 1}, "level2.nonsense"),
    ],
)
def test_invalid_values_are_refused_naming_the_field(overrides: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(overrides=overrides)
    assert info.value.field == field
    assert field in str(info.value)


def test_a_config_built_in_code_is_validated_whole_each_error_named_from_the_root() -> None:
    from contract.settings import validate_settings
    from controller.config import Level2Config

    bad = replace(ControllerConfig(), level2=Level2Config(f_l0_n=-1.0))
    with pytest.raises(ConfigError) as info:
        validate_settings(bad)
    assert info.value.field == "level2.f_l0_n"  # the section's own check, named by the loader
    with pytest.raises(ConfigError) as info:
        bad.level2.validate()
    assert info.value.field == "f_l0_n"  # a section names its fields relative to itself


def test_an_unknown_field_is_refused_with_the_fields_its_table_has() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(overrides={"level1.u_plis": 0.01})
    assert info.value.field == "level1.u_plis"
    assert "is not a field of Level1Config" in str(info.value) and "u_plus" in str(info.value)


def test_unknown_table_in_a_file_is_refused(tmp_path) -> None:
    p = tmp_path / "p.toml"
    p.write_text("[level5]\nk = 1\n")
    with pytest.raises(ConfigError, match="level5"):
        load_config(p)


def test_missing_and_malformed_files_are_refused(tmp_path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("ts_s = = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_cli_style_override_parses_toml_values() -> None:
    assert parse_override("level1.axes=['roll','pitch','yaw']") == ("level1.axes", ["roll", "pitch", "yaw"])
    assert parse_override("level1.u_plus=0.01") == ("level1.u_plus", 0.01)
    with pytest.raises(ConfigError):
        parse_override("level1.u_plus")


def test_a_joint_state_rate_the_robot_would_ignore_is_refused_naming_the_field() -> None:
    from bridge.site_config import SiteConfig
    from contract.settings import load_toml

    for bad in (0, -5, 5000):
        with pytest.raises(ConfigError, match="joint_state_rate_hz"):
            load_toml(SiteConfig, None, {"robot.joint_state_rate_hz": bad})


def test_the_bridge_and_the_controller_enforce_one_set_of_safety_limits() -> None:
    from bridge.site_config import WatchdogConfig
    from contract.limits import SafetyLimits

    assert WatchdogConfig().limits() == SafetyConfig().limits() == SafetyLimits()
    site = load_toml(WatchdogConfig, None, {"speed_ratio": 0.3, "force_limit_n": 30.0})
    assert site.limits() == SafetyLimits(speed_ratio=0.3, force_limit_n=30.0)
    with pytest.raises(ConfigError) as err:
        load_toml(WatchdogConfig, None, {"speed_ratio": 1.5})  # checked by the one definition, for both
    assert err.value.field == "speed_ratio"
