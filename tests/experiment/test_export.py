"""`rlplaybook export RUN --out model.pt`: one file that `rlplaybook.load` turns back into the
trained agent, without the run directory, loaded with weights_only (no code runs)."""

import shutil

import numpy as np
import pytest

import rlplaybook
from rlplaybook.cli import main
from rlplaybook.core.errors import CheckpointError, ConfigError
from rlplaybook.experiment.export import export_run

TINY = ["--set", "progress=off", "--set", "tensorboard=false", "--set", "eval_episodes=2"]


@pytest.mark.parametrize("algo, env, sets", [
    ("ppo", "CartPole-v1", ["--set", "n_steps=64", "--set", "normalize_obs=true"]),
    ("sac", "Pendulum-v1", ["--set", "learning_starts=64", "--set", "batch_size=32", "--set", "hidden_sizes=32"]),
])
def test_an_exported_model_acts_like_the_run_without_the_run_directory(tmp_path, capsys, algo, env, sets):
    run_dir, model = str(tmp_path / "run"), str(tmp_path / "model.pt")
    assert main(["train", algo, "--env", env, "--steps", "256", "--run-dir", run_dir, *TINY, *sets]) == 0
    assert main(["export", run_dir, "--out", model]) == 0
    assert capsys.readouterr().out.strip().endswith("model.pt")
    from_run = rlplaybook.load(run_dir)
    obs = np.stack([from_run.make_env().reset(seed=s)[0] for s in range(5)])
    expected = from_run.predict(obs)
    shutil.rmtree(run_dir)  # the file alone is enough
    from_file = rlplaybook.load(model)
    np.testing.assert_array_equal(from_file.predict(obs), expected)  # normalisation included
    assert from_file.evaluate(episodes=2)["eval/episodes"] == 2


def test_export_refuses_a_folder_and_load_refuses_a_training_checkpoint(tmp_path, capsys):
    run_dir = str(tmp_path / "run")
    assert main(["train", "ppo", "--env", "CartPole-v1", "--steps", "128", "--run-dir", run_dir,
                 "--set", "n_steps=64", *TINY]) == 0
    with pytest.raises(ConfigError, match="is a folder; name the model file"):
        export_run(run_dir, str(tmp_path))
    with pytest.raises(CheckpointError, match="is a training checkpoint, not an exported model"):
        rlplaybook.load(f"{run_dir}/checkpoints/final.pt")
