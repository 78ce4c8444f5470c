"""`rlplaybook curves RUN_DIR`: the seed's three curves from a run's metrics."""

from __future__ import annotations

import os

from rlplaybook.cli import main


def test_curves_from_a_shaped_curriculum_run_and_a_randomized_run(tmp_path, capsys):
    grid = str(tmp_path / "grid")
    assert main(["train", "q-learning", "--env", "rlplaybook/GridWorld-v0", "--steps", "1500",
                 "--run-dir", grid, "--set", "shaping=distance", "--set", "curriculum=adaptive",
                 "--set", "curriculum_window=5", "--set", "env_kwargs={size: [6, 6]}",
                 "--set", "tensorboard=false", "--set", "progress=off"]) == 0
    assert main(["curves", grid]) == 0
    assert os.path.getsize(os.path.join(grid, "curves.png")) > 10_000
    cart = str(tmp_path / "cart")
    assert main(["train", "random", "--env", "rlplaybook/CartPoleParam-v0", "--steps", "1000",
                 "--run-dir", cart, "--set", "randomize={length: [0.4, 0.6]}",
                 "--set", "randomize_heldout={length: [1.5, 2.0, log]}", "--set", "eval_every=500",
                 "--set", "tensorboard=false", "--set", "progress=off"]) == 0
    out = str(tmp_path / "plots" / "c.png")
    assert main(["curves", cart, "--out", out]) == 0
    assert os.path.isfile(out)


def test_curves_of_a_plain_run_is_a_one_line_error(tmp_path, capsys):
    plain = str(tmp_path / "plain")
    assert main(["train", "random", "--env", "CartPole-v1", "--steps", "200", "--run-dir", plain,
                 "--set", "tensorboard=false", "--set", "progress=off"]) == 0
    capsys.readouterr()
    assert main(["curves", plain]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no curriculum/, eval_heldout/ or shaping/ metrics" in err
    assert main(["curves", str(tmp_path / "nothing")]) == 2
    assert "has no metrics.jsonl" in capsys.readouterr().err
