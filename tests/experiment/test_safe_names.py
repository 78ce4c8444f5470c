"""One name sanitiser: every name made from input that becomes a path component (default run
directories, sweep directories and trial names, video files) is one `check_name` accepts."""

import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rlplaybook.experiment import run
from rlplaybook.experiment.guards import NAME_MAX, check_name, safe_name
from rlplaybook.experiment.sweep import default_sweep_dir, trial_name


@given(st.text(max_size=400))
def test_any_text_becomes_a_name_check_name_accepts(text):
    name = safe_name(text)
    assert check_name(name) == name and os.sep not in name and len(name) <= NAME_MAX


@pytest.mark.parametrize("text, fill, expected", [
    ("ppo-CartPole-v1-s0", "_", "ppo-CartPole-v1-s0"),  # a good name is kept as it is
    ("lr=0.001-s3", "_", "lr=0.001-s3"),
    ("rlplaybook/GridWorld-v0", "-", "rlplaybook-GridWorld-v0"),
    ("lr=../../etc-s0", "_", "lr=._._etc-s0"),
    ("../x", "_", "x"),
    ("", "_", "unnamed"),
])
def test_safe_name_keeps_good_names_and_repairs_bad_ones(text, fill, expected):
    assert safe_name(text, fill) == expected


def test_long_names_stay_distinct():
    a, b = safe_name("x" * 300 + "a"), safe_name("x" * 300 + "b")
    assert a != b and len(a) == len(b) == NAME_MAX and a.startswith("x" * 100)


def test_run_sweep_and_trial_names_use_it():
    spec = run.resolve("ppo", "rlplaybook/GridWorld-v0")
    for path in (run.default_run_dir(spec, root="runs"), default_sweep_dir("ppo", "ALE/Pong-v5")):
        folder, name = os.path.split(path)
        assert folder in ("runs", "sweeps") and check_name(name) == name
    for hostile in ("../../etc", "/abs/path", "..", "a/../../b", "v" * 500):
        name = trial_name({"lr": hostile}, 0)
        assert check_name(name) == name
