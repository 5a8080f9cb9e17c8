"""Typed configs: unknown keys, wrong types and missing fields are one-line errors naming file and key."""
from dataclasses import dataclass, field
from typing import Literal

import pytest

from mmpc import config
from mmpc.errors import ConfigError


@dataclass
class Noise:
    sigma_m: float = 0.01
    seed: int | None = None


@dataclass
class Schema:
    period_s: float  # required
    mode: Literal["fast", "exact"] = "fast"
    enabled: bool = True
    gains: list[float] = field(default_factory=lambda: [1.0, 2.0])
    q0_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise: Noise = field(default_factory=Noise)
    extra: dict[str, int] = field(default_factory=dict)
    name: str | None = None


def test_layers_apply_in_order(tmp_path):
    f = tmp_path / "a.yaml"
    f.write_text("period_s: 0.1\nnoise: {sigma_m: 0.5}\ngains: [3, 4]\n")
    params = config.load(Schema, [(str(f), config.load_yaml(f)), ("--set", config.parse_set(["noise.seed=7", "mode=exact"]))])
    assert params == Schema(period_s=0.1, mode="exact", gains=[3.0, 4.0], noise=Noise(0.5, 7))
    assert isinstance(params.gains[0], float)


def test_defaults_fill_nested_mappings():
    params = config.from_dict(Schema, {"period_s": 1, "noise": {"seed": 3}}, source="x")
    assert params.noise == Noise(0.01, 3) and params.period_s == 1.0


@pytest.mark.parametrize("data, match", [
    ({"period_s": 0.1, "perod": 1}, r"^f\.yaml: unknown key 'perod' \(expected one of: period_s, mode,"),
    ({"period_s": 0.1, "noise": {"sigma": 1}}, r"^f\.yaml: unknown key 'noise\.sigma' \(expected one of: sigma_m, seed\)$"),
    ({"period_s": "fast"}, r"^f\.yaml: key 'period_s': expected float, got 'fast' \(str\)$"),
    ({"period_s": True}, r"key 'period_s': expected float, got True \(bool\)"),
    ({"period_s": 1, "enabled": "yes"}, r"key 'enabled': expected bool"),
    ({"period_s": 1, "mode": "slow"}, r"key 'mode': expected one of 'fast', 'exact', got 'slow'"),
    ({"period_s": 1, "gains": [1, "x"]}, r"key 'gains\[1\]': expected float"),
    ({"period_s": 1, "q0_rad": [1, 2]}, r"key 'q0_rad': expected 3 items"),
    ({"period_s": 1, "noise": {"seed": 1.5}}, r"key 'noise\.seed': expected int or null, got 1\.5"),
    ({"period_s": 1, "extra": {"a": "b"}}, r"key 'extra\.a': expected int"),
    ({"period_s": 1, "noise": 3}, r"key 'noise': expected a mapping \(Noise\)"),
    ({}, r"^f\.yaml: missing key 'period_s' \(expected float\)$"),
])
def test_errors_name_file_key_and_expectation(data, match):
    with pytest.raises(ConfigError, match=match) as info:
        config.from_dict(Schema, data, source="f.yaml")
    assert "\n" not in str(info.value)


def test_each_layer_is_checked_under_its_own_name(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("period_s: 1\nnoize: {}\n")
    with pytest.raises(ConfigError, match=r"base\.yaml: unknown key 'noize'"):
        config.load(Schema, [(str(base), config.load_yaml(base)), ("top.yaml", {"mode": "fast"})])
    with pytest.raises(ConfigError, match=r"^top\.yaml: missing key 'period_s'"):
        config.load(Schema, [("base.yaml", {"mode": "fast"}), ("top.yaml", {"enabled": False})])


def test_yaml_errors_name_file_and_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("a: 1\nb: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: line \d+: invalid YAML"):
        config.load_yaml(f)
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping at the top, got list"):
        config.load_yaml(f)
    with pytest.raises(ConfigError, match="cannot read"):
        config.load_yaml(tmp_path / "missing.yaml")


def test_floats_written_as_yaml_1_1_strings_are_accepted():
    assert config.from_dict(Schema, {"period_s": "1e-3"}, source="x").period_s == 1e-3


def test_parse_set():
    assert config.parse_set(["a.b.c=1", "a.d=[1, 2]", "e=text", "f="]) == {"a": {"b": {"c": 1}, "d": [1, 2]}, "e": "text", "f": ""}
    with pytest.raises(ConfigError, match="expected key=value"):
        config.parse_set(["novalue"])


def test_to_dict_round_trips():
    params = Schema(period_s=0.2, q0_rad=(1.0, 2.0, 3.0), extra={"k": 1})
    assert config.from_dict(Schema, config.to_dict(params), source="x") == params
