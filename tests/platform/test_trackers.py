"""Each tracker against the real package: TensorBoard event files (scalars, config text and the
custom-scalar layout) read back with tensorboard's EventAccumulator, the local MLflow store
read back with MlflowClient, and the W&B offline run file decoded record by record."""

from __future__ import annotations

import glob
import json
import struct

import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.track.layouts import LAYOUTS, custom_scalar_layout, layouts_for

SETS = {"n_envs": 2, "n_steps": 64, "eval_episodes": 2, "progress": "off", "lr": 0.0007}


def tiny_ppo(tmp_path, **extra):
    spec = run.resolve("ppo", "CartPole-v1", sets={**SETS, **extra}, flags={"total_steps": 512})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    return run_dir, rows


def logged(rows, key):
    return [(r["time/steps"], r[key]) for r in rows if key in r]


def same_series(got, want):
    assert want, "nothing logged to compare against"
    assert [s for s, _ in got] == [s for s, _ in want]
    assert [v for _, v in got] == pytest.approx([v for _, v in want], rel=1e-6)


def test_tensorboard_layout_scalars_and_config(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.custom_scalar import layout_pb2
    from tensorboard.util import tensor_util

    run_dir, rows = tiny_ppo(tmp_path)
    ea = EventAccumulator(f"{run_dir}/tb", size_guidance={"tensors": 0, "scalars": 0})
    ea.Reload()
    got = [(e.step, e.value) for e in ea.Scalars("episode/return_mean")]
    same_series(got, logged(rows, "episode/return_mean"))
    layout = layout_pb2.Layout.FromString(
        tensor_util.make_ndarray(ea.Tensors("custom_scalars__config__")[0].tensor_proto).item())
    [category] = layout.category
    assert category.title == "PPO / Actor-Critic"
    titles = [chart.title for chart in category.chart]
    assert titles == list(LAYOUTS["ppo"][1])  # the seed's panels, in the seed's order
    assert titles[:5] == ["Episode Return (mean & median)", "Success Rate", "Entropy",
                          "KL to Old Policy", "Clip Fraction"]
    entropy = next(c for c in category.chart if c.title == "Entropy")
    assert list(entropy.multiline.tag) == ["(ppo|a2c|reinforce)/entropy"]
    text = tensor_util.make_ndarray(ea.Tensors("config/text_summary")[0].tensor_proto).item().decode()
    assert "lr: 0.0007" in text and "algo: ppo" in text


def test_layout_choice_per_family():
    assert layouts_for("ppo") == ["ppo"] and layouts_for("a2c") == ["ppo"]
    assert layouts_for("sac") == ["sac"] and layouts_for("dqn") == ["sac"]
    assert layouts_for("mpc") == ["model_based"] and layouts_for("mbpo") == ["model_based", "sac"]
    assert layouts_for("random") == ["ppo", "sac", "model_based"]
    assert layouts_for("ppo", "off") == []
    mb = custom_scalar_layout(["model_based"])["Model-Based (MPC / MBPO / Dreamer)"]
    assert mb["MPC Planning"] == ["Multiline", ["mpc/plan_value", "mpc/realized_return"]]
    assert list(mb)[:3] == ["Episode Return", "Model Error", "Ensemble Disagreement"]
    sac = custom_scalar_layout(["sac"])["SAC"]
    assert sac["Policy Entropy & alpha"] == ["Multiline", ["sac/policy_entropy", "sac/alpha"]]


def test_mlflow_local_store_under_the_run_dir(tmp_path):
    from mlflow.tracking import MlflowClient

    run_dir, rows = tiny_ppo(tmp_path, mlflow="true", tensorboard="false")
    client = MlflowClient(tracking_uri=f"sqlite:///{run_dir}/mlflow.db")
    [mlrun] = client.search_runs([client.get_experiment_by_name("rlplaybook").experiment_id])
    assert mlrun.data.params["lr"] == "0.0007" and mlrun.data.params["algo"] == "ppo"
    assert mlrun.info.status == "FINISHED"
    history = client.get_metric_history(mlrun.info.run_id, "episode/return_mean")
    same_series([(m.step, m.value) for m in history], logged(rows, "episode/return_mean"))
    kl = client.get_metric_history(mlrun.info.run_id, "ppo/approx_kl")
    same_series([(m.step, m.value) for m in kl], logged(rows, "ppo/approx_kl"))


def test_mlflow_honours_a_tracking_uri(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # the quick file store, for this test
    uri = f"file://{tmp_path}/elsewhere"
    run_dir, rows = tiny_ppo(tmp_path, mlflow="true", mlflow_uri=uri, mlflow_experiment="exp1",
                             tensorboard="false")
    assert not glob.glob(f"{run_dir}/mlflow.db")
    client = MlflowClient(tracking_uri=uri)
    [mlrun] = client.search_runs([client.get_experiment_by_name("exp1").experiment_id])
    evals = client.get_metric_history(mlrun.info.run_id, "eval/return_mean")
    assert [m.value for m in evals] == pytest.approx([v for _, v in logged(rows, "eval/return_mean")])


def read_wandb_records(path):
    """Decode a W&B run file: a 7-byte header (':W&B', magic, version), then LevelDB-log
    framing (32 KiB blocks; each chunk: crc32 4 bytes, length 2, type 1 = full/first/middle/last)
    around protobuf `Record`s."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = open(path, "rb").read()
    assert data[:4] == b":W&B"
    records, pos, pending = [], 7, b""
    block = 32768
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # block tail too short for a chunk header: padding
            pos += block - pos % block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 0 and length == 0:
            break
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            rec = pb.Record()
            rec.ParseFromString(pending)
            records.append(rec)
    return records


def test_wandb_offline_run_files(tmp_path):
    run_dir, rows = tiny_ppo(tmp_path, wandb="true", tensorboard="false")
    [path] = glob.glob(f"{run_dir}/wandb/offline-run-*/run-*.wandb")
    records = read_wandb_records(path)
    kinds = [r.WhichOneof("record_type") for r in records]
    assert "run" in kinds and "history" in kinds
    [run_rec] = [r.run for r in records if r.WhichOneof("record_type") == "run"]
    config = {i.key: json.loads(i.value_json) for i in run_rec.config.update}
    assert config["lr"] == 0.0007 and config["algo"] == "ppo"
    assert run_rec.project == "rlplaybook"
    history = []
    for r in records:
        if r.WhichOneof("record_type") == "history":
            items = {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in r.history.item}
            if "episode/return_mean" in items:
                history.append((items["_step"], items["episode/return_mean"]))
    same_series(history, logged(rows, "episode/return_mean"))


@pytest.mark.parametrize("key,value", [("wandb_mode", "onlin"), ("tb_layouts", "dreamer"),
                                       ("mlflow", "perhaps")])
def test_bad_tracker_settings_are_config_errors(key, value):
    with pytest.raises(ConfigError, match=key):
        run.resolve("ppo", "CartPole-v1", sets={key: value})
