"""Per-episode checkpoints of PILCO training: a stopped run resumes and ends as the whole run."""

import json

import numpy as np
import pytest
import torch

from benchmarks import train_checkpoint
from benchmarks.registry import algo_config
from benchmarks.train import train_pilco
from benchmarks.train_checkpoint import CHECKPOINT, CheckpointMismatchError
from pi_pilco import PiPILCO

TINY = {
    "model": {
        "horizon": 5,
        "action_repeat": 2,
        "policy_iterations": 3,
        "restart_screen_iterations": 1,  # screened restarts resume too
        "gp_iterations": 3,
        "initial_state_samples": 10,
        "policy_kwargs": {"n_basis": 4},
    },
    # never solved (a success above 1), so every episode runs
    "train": {"max_episodes": 4, "success_target": 2.0},
    "eval": {"n_episodes": 3, "steps": 20},
}
SYSTEMS = {"pendulum": "pi_mdp/Pendulum-v0", "cartpole": "pi_mdp/CartpoleSwingup-v0"}


class StopError(Exception):
    """Stands for the end of a session between two episodes."""


def config(system):
    cfg = algo_config("pilco", system, TINY)
    if system == "cartpole":
        cfg["model"]["episode_steps"] = 10
    return cfg


def stop_after(monkeypatch, episodes):
    save = train_checkpoint.save_checkpoint

    def save_then_stop(folder, model, identity, progress):
        save(folder, model, identity, progress)
        if len(progress["episodes"]) == episodes:
            raise StopError

    monkeypatch.setattr(train_checkpoint, "save_checkpoint", save_then_stop)


def without_times(history):
    return [{k: v for k, v in row.items() if not k.endswith("seconds")} for row in history]


@pytest.mark.parametrize(("system", "variant"), [("pendulum", "pi"), ("cartpole", "natural")])
def test_a_run_stopped_between_episodes_resumes_and_ends_as_the_whole_run(
    tmp_path, monkeypatch, system, variant
):
    cfg = config(system)
    whole = train_pilco(SYSTEMS[system], variant, 3, cfg, tmp_path / "whole")
    with monkeypatch.context() as patch:
        stop_after(patch, 2)
        with pytest.raises(StopError):
            train_pilco(SYSTEMS[system], variant, 3, cfg, tmp_path / "stopped")
    assert (tmp_path / "stopped" / CHECKPOINT / "state.json").exists()
    assert not (tmp_path / "stopped" / "train.json").exists()
    # other work in the same process between the stop and the resume draws from the
    # global streams: the resumed run must not depend on it
    np.random.uniform(size=7)
    torch.rand(5)
    resumed = train_pilco(SYSTEMS[system], variant, 3, cfg, tmp_path / "stopped")
    assert resumed["episodes"] == whole["episodes"] == 4
    assert without_times(resumed["history"]) == without_times(whole["history"])
    assert resumed["command"] == whole["command"] and len(resumed["resumed_by"]) == 1
    assert "resumed_by" not in whole
    # the times of both parts add up; the stopping tests are timed apart from the training
    assert resumed["test_wall_seconds"] > 0
    total = resumed["train_wall_seconds"] + resumed["test_wall_seconds"]
    assert resumed["wall_seconds"] == pytest.approx(total)
    assert resumed["history"][-1]["wall_seconds"] == pytest.approx(total)
    assert sum(row.get("test_seconds", 0.0) for row in resumed["history"]) == pytest.approx(
        resumed["test_wall_seconds"]
    )
    assert not (tmp_path / "stopped" / CHECKPOINT).exists()  # gone with the run's own files
    a, b = (PiPILCO.load(tmp_path / f / "model.zip") for f in ("whole", "stopped"))
    np.testing.assert_array_equal(a.inputs, b.inputs)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_a_run_solved_at_its_last_checkpoint_writes_its_files_without_training(
    tmp_path, monkeypatch
):
    cfg = config("pendulum")
    cfg["train"] = {"max_episodes": 3, "success_target": 0.0}  # solved at the first test
    with monkeypatch.context() as patch:
        stop_after(patch, 2)
        with pytest.raises(StopError):
            train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    monkeypatch.setattr(PiPILCO, "learn", lambda *a, **k: pytest.fail("trained again"))
    result = train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    assert result["solved"] and result["episodes"] == 2


def test_each_episode_names_its_cpu_and_a_resume_on_another_says_so(tmp_path, monkeypatch, capsys):
    from benchmarks import _io

    cfg = config("pendulum")
    cfg["train"]["max_episodes"] = 3
    with monkeypatch.context() as patch:
        stop_after(patch, 2)
        with pytest.raises(StopError):
            train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    here = _io.cpu_kind()
    monkeypatch.setattr(_io, "cpu_model", lambda: "Other CPU 9000")
    capsys.readouterr()
    result = train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    assert [row["cpu"] for row in result["history"]] == [here, here, result["history"][2]["cpu"]]
    assert result["history"][2]["cpu"].startswith("Other CPU 9000 (")
    out = capsys.readouterr().out
    assert f"episode 2 ran on {here}, this machine is Other CPU 9000" in out


def test_a_checkpoint_of_another_run_is_refused_by_name(tmp_path, monkeypatch):
    cfg = config("pendulum")
    with monkeypatch.context() as patch:
        stop_after(patch, 1)
        with pytest.raises(StopError):
            train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    other = config("pendulum")
    other["model"]["horizon"] = 6
    named = r"config.model.horizon: 5 there, 6 here\). Delete that folder"
    with pytest.raises(CheckpointMismatchError, match=named):
        train_pilco(SYSTEMS["pendulum"], "pi", 0, other, tmp_path / "cell")
    with pytest.raises(CheckpointMismatchError, match=r"seed: 0 there, 1 here"):
        train_pilco(SYSTEMS["pendulum"], "pi", 1, cfg, tmp_path / "cell")
    state = tmp_path / "cell" / CHECKPOINT / "state.json"
    saved = json.loads(state.read_text())
    saved["identity"]["git"] = "0000000"
    state.write_text(json.dumps(saved))
    with pytest.raises(CheckpointMismatchError, match=r"git: '0000000' there"):
        train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")


def test_a_checkpoint_whose_model_is_ahead_of_its_state_is_discarded(tmp_path, monkeypatch, capsys):
    cfg = config("pendulum")
    with monkeypatch.context() as patch:
        stop_after(patch, 2)
        with pytest.raises(StopError):
            train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    state = tmp_path / "cell" / CHECKPOINT / "state.json"
    saved = json.loads(state.read_text())
    saved["n_episodes"] = 1  # as if the run died between writing the model and the state
    state.write_text(json.dumps(saved))
    result = train_pilco(SYSTEMS["pendulum"], "pi", 0, cfg, tmp_path / "cell")
    assert "disagree; the checkpoint is discarded" in capsys.readouterr().out
    assert "resumed_by" not in result and result["episodes"] == 4


def test_a_study_cell_stopped_mid_training_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    import yaml

    from benchmarks.registry import study_config
    from benchmarks.sweep import cells_of, prepare_root, run_sweep

    study_file = tmp_path / "study.yaml"
    over = {**TINY, "train": {"max_episodes": 3, "success_target": 1.0}}
    study_file.write_text(
        yaml.safe_dump(
            {
                "systems": ["pendulum"],
                "algos": {"pilco": {"variants": ["pi"], "seeds": [0]}},
                "eval": {"n_episodes": 2, "seed": 1, "steps": 20, "grids": ["length"]},
                "overrides": {"pilco": {"pendulum": over}},
            }
        )
    )
    study = study_config(study_file)
    root = tmp_path / "study"
    prepare_root(root, study)
    (cell,) = cells_of(study)
    folder = root / "cells" / cell.key
    with monkeypatch.context() as patch:
        stop_after(patch, 2)
        with pytest.raises(StopError):
            run_sweep([cell], study, root, workers=1)
    (folder / "eval_stale.json").write_text("{}")  # not the checkpoint's: removed
    assert run_sweep([cell], study, root, workers=1) == [cell.key]
    record = json.loads((folder / "train.json").read_text())
    assert len(record["resumed_by"]) == 1 and record["episodes"] == 3
    assert not (folder / "eval_stale.json").exists() and (folder / "eval_length.json").exists()
    assert not (folder / CHECKPOINT).exists()
