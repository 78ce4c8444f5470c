from dataclasses import dataclass
from typing import Literal

import pytest

from rlplaybook.core.config import apply_overrides, coerce, describe, param, parse_set_args, validate
from rlplaybook.core.errors import ConfigError


@dataclass
class Demo:
    lr: float = param(3e-4, "learning rate", min=0.0, min_exclusive=True)
    epochs: int = param(10, "epochs", min=1, max=100)
    schedule: Literal["linear", "cosine"] = param("linear", "lr schedule")
    hidden_sizes: tuple[int, ...] = param((64, 64), "hidden layers")
    target_kl: float | None = param(None, "early stop")
    norm: bool = param(True, "normalize")
    extra: dict = param({}, "kwargs")


def test_set_values_are_coerced_to_field_types():
    cfg = apply_overrides(Demo(), parse_set_args(
        ["lr=1e-3", "epochs=4", "schedule=cosine", "hidden_sizes=32,16", "target_kl=0.02",
         "norm=false", "extra={size: 5}"]))
    assert cfg == Demo(lr=1e-3, epochs=4, schedule="cosine", hidden_sizes=(32, 16),
                       target_kl=0.02, norm=False, extra={"size": 5})


@pytest.mark.parametrize("text", ["64,32", "[64, 32]", "(64, 32)", " [64,32] "])
def test_tuples_take_comma_lists_and_yaml_flow_lists(text):
    cfg = apply_overrides(Demo(), parse_set_args([f"hidden_sizes={text}"]))
    assert cfg.hidden_sizes == (64, 32)


def test_none_is_accepted_only_for_optional_fields():
    assert apply_overrides(Demo(target_kl=0.1), {"target_kl": "none"}).target_kl is None
    with pytest.raises(ConfigError, match="'lr'.*None"):
        apply_overrides(Demo(), {"lr": None})


def test_unknown_key_names_it_and_suggests_the_close_match():
    with pytest.raises(ConfigError, match=r"unknown config key 'epoch'; did you mean 'epochs'"):
        apply_overrides(Demo(), {"epoch": 3})


@pytest.mark.parametrize(
    "key,value,pattern",
    [
        ("epochs", "three", r"'epochs': value 'three' is not a int"),
        ("epochs", 2.5, r"'epochs': value 2.5 is not a int"),
        ("epochs", True, r"'epochs': value True is not a int"),
        ("norm", "maybe", r"'norm': value 'maybe' is not a bool"),
        ("lr", 0.0, r"'lr': value 0.0 is out of range \(0, inf\)"),
        ("epochs", 101, r"'epochs': value 101 is out of range \[1, 100\]"),
        ("schedule", "cosin", r"'cosin'; did you mean 'cosine'"),
        ("hidden_sizes", "64,x", r"'hidden_sizes'"),
        ("hidden_sizes", "[64, x]", r"'hidden_sizes'"),
        ("lr", "nan", r"'lr': value nan is not finite"),
    ],
)
def test_bad_values_are_named_with_what_is_allowed(key, value, pattern):
    with pytest.raises(ConfigError, match=pattern):
        apply_overrides(Demo(), {key: value})


def test_validate_checks_defaults_too():
    with pytest.raises(ConfigError, match="out of range"):
        validate(Demo(epochs=0))


def test_set_needs_key_equals_value():
    with pytest.raises(ConfigError, match="key=value"):
        parse_set_args(["lr"])


def test_describe_lists_every_field_with_default_and_help():
    rows = {r[0]: r for r in describe(Demo)}
    assert set(rows) == {"lr", "epochs", "schedule", "hidden_sizes", "target_kl", "norm", "extra"}
    assert rows["epochs"][2] == "10" and "epochs" in rows["epochs"][3] and "[1, 100]" in rows["epochs"][3]


def test_int_accepts_scientific_notation_that_is_integral():
    assert coerce("steps", "1e5", int) == 100000
