"""pi-bench end to end on a tiny pendulum study, resume, bad input, and the Ray executor."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import yaml

from benchmarks import executors
from benchmarks import sweep as sweep_module
from benchmarks._io import decode_array
from benchmarks.cli import main
from benchmarks.estimation_report import scale_errors
from benchmarks.registry import ConfigError, study_config
from benchmarks.report import write_report
from benchmarks.sweep import cells_of, prepare_root, run_sweep
from pi_pilco import PiPILCO

TINY_PILCO = {
    "model": {
        "horizon": 5,
        "action_repeat": 2,
        "policy_iterations": 2,
        # one full restart: the pendulum config's screening at 20 needs more iterations
        "policy_restarts": 1,
        "restart_screen_iterations": None,
        "gp_iterations": 3,
        "initial_state_samples": 10,
        "policy_kwargs": {"n_basis": 4},
    },
    "train": {"max_episodes": 2},
    "eval": {"n_episodes": 2},
}


def tiny_sets():
    """TINY_PILCO as pi-bench --set arguments (JSON values are YAML)."""
    return [
        arg
        for section, entries in TINY_PILCO.items()
        for key, value in entries.items()
        for arg in ("--set", f"{section}.{key}={json.dumps(value)}")
    ]


def tiny_study(tmp_path, seeds=(0,), grids=("mass_length", "length", "mass")):
    study = {
        "systems": ["pendulum"],
        "algos": {"pilco": {"variants": ["natural", "pi"], "seeds": list(seeds)}},
        "eval": {"n_episodes": 2, "seed": 1, "steps": 20, "grids": list(grids)},
        "overrides": {"pilco": {"pendulum": TINY_PILCO}},
    }
    path = tmp_path / "study_tiny.yaml"
    path.write_text(yaml.safe_dump(study))
    return path


def test_reproduce_end_to_end(tmp_path, capsys):
    out = tmp_path / "study"
    main(["reproduce", "--config", str(tiny_study(tmp_path)), "--out", str(out), "--workers", "1"])
    report = out / "report"
    for name in (
        "summary.md",
        "headline.csv",
        "metrics.json",
        "heatmaps_pendulum.png",
        "control_area_pendulum.png",
        "equivariance_pendulum.png",
        "equivariance_pendulum.json",
        "learning_curves_pendulum.png",
    ):
        assert (report / name).exists(), name
    summary = (report / "summary.md").read_text()
    assert "| pendulum | pilco | pi |" in summary and "| pendulum | pilco | natural |" in summary
    assert "Incomplete" not in summary
    assert list((report / "tb").iterdir())
    cell = out / "cells" / "pendulum-pilco-pi-seed0"
    for name in (
        "train.json",
        "model.zip",
        "eval_mass_length.json",
        "eval_length.json",
        "eval_mass.json",
    ):
        assert (cell / name).exists(), name
    grid = json.loads((cell / "eval_mass_length.json").read_text())
    assert grid["shape"] == [11, 11] and len(grid["rows"]) == 121
    # the report command alone rebuilds it
    main(["report", str(out), "--no-figures"])
    assert "S(0.9)" in capsys.readouterr().out
    # figures of a system no longer in the study are removed, not left stale
    (report / "heatmaps_cartpole.png").write_bytes(b"stale")
    main(["report", str(out)])
    assert not (report / "heatmaps_cartpole.png").exists()
    assert (report / "heatmaps_pendulum.png").exists()
    assert (report / "equivariance_pendulum.json").exists()  # rewritten data is no stale file
    # a new report replaces the TensorBoard images of the last one (two runs, one event file)
    assert len(list((report / "tb").glob("events.out.tfevents.*"))) == 1
    # a cell without one of its evaluations is named as unfinished
    (cell / "eval_mass.json").unlink()
    main(["report", str(out), "--no-figures"])
    summary = (report / "summary.md").read_text()
    assert (
        "**Incomplete:** 1 of the study's 2 cells (`study.json`) are not finished (the tables "
        "below hold what they have done so far): `pendulum-pilco-pi-seed0`." in summary
    )


def test_resume_does_no_finished_cell_twice(tmp_path, monkeypatch):
    study = study_config(tiny_study(tmp_path, grids=("length",)))
    root = tmp_path / "study"
    prepare_root(root, study)
    cells = cells_of(study)
    calls = []
    real_run = sweep_module.run_cell

    def flaky(cell, study, root_str, parallel_restarts=False):
        calls.append(cell.key)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the sweep is killed during its second cell
        return real_run(cell, study, root_str, parallel_restarts)

    monkeypatch.setattr(executors, "run_cell", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(cells, study, root, workers=1)
    first = root / "cells" / cells[0].key
    stamp = (first / "train.json").stat().st_mtime_ns
    calls.clear()
    monkeypatch.setattr(executors, "run_cell", real_run)
    done = run_sweep(cells, study, root, workers=1)
    assert done == [cells[1].key]  # only the unfinished cell
    assert (first / "train.json").stat().st_mtime_ns == stamp
    assert run_sweep(cells, study, root, workers=1) == []


def test_output_folder_of_another_configuration_is_refused(tmp_path):
    root = tmp_path / "study"
    study = study_config(tiny_study(tmp_path))
    prepare_root(root, study)
    other_eval = {**study, "eval": {**study["eval"], "n_episodes": 3}}
    with pytest.raises(ConfigError, match=r"another configuration: eval.n_episodes is 2 there, 3"):
        prepare_root(root, other_eval)
    other_model = json.loads(json.dumps(study))
    other_model["overrides"]["pilco"]["pendulum"]["model"]["horizon"] = 6
    with pytest.raises(ConfigError, match=r"overrides.pilco.pendulum is"):
        prepare_root(root, other_model)


def test_a_study_folder_takes_more_seeds_and_pairs(tmp_path):
    root = tmp_path / "study"
    prepare_root(root, study_config(tiny_study(tmp_path)))
    prepare_root(root, study_config(tiny_study(tmp_path, seeds=(1, 0))))
    marker = json.loads((root / "study.json").read_text())
    assert marker["algos"]["pilco"]["seeds"] == [0, 1]
    sac_cartpole = {
        "systems": ["cartpole"],
        "algos": {"sac": {"variants": ["dr"], "seeds": [0]}},
        "eval": {"n_episodes": 2, "seed": 1, "steps": 20, "grids": ["length"]},
        "overrides": {},
    }
    prepare_root(root, sac_cartpole)
    marker = json.loads((root / "study.json").read_text())
    assert marker["pairs"] == [["pilco", "pendulum"], ["sac", "cartpole"]]
    # PILCO on the cart-pole was never run here: its own override is no conflict
    pilco_cartpole = {
        **sac_cartpole,
        "algos": {"pilco": {"variants": ["pi"], "seeds": [0]}},
        "overrides": {"pilco": {"cartpole": {"model": {"horizon": 9}}}},
    }
    prepare_root(root, pilco_cartpole)
    marker = json.loads((root / "study.json").read_text())
    assert ["pilco", "cartpole"] in marker["pairs"]
    assert marker["overrides"]["pilco"]["cartpole"] == {"model": {"horizon": 9}}
    with pytest.raises(ConfigError, match=r"overrides\.pilco\.cartpole"):
        prepare_root(root, {**pilco_cartpole, "overrides": {}})


def test_train_twice_into_one_folder_with_two_seeds(tmp_path):
    out = tmp_path / "runs"
    sets = tiny_sets()
    for seed in ("0", "1"):
        main(["train", "--algo", "pilco", "--env", "pendulum", "--seed", seed, *sets,
              "--out", str(out)])  # fmt: skip
    for seed in (0, 1):
        assert (out / "cells" / f"pendulum-pilco-pi-seed{seed}" / "train.json").exists()


def test_parallel_restarts_are_a_way_to_run_not_a_config(tmp_path):
    """--parallel-restarts trains the same cell (the same config, policy and data) in two
    processes, records it per episode, and a resumed or repeated run may choose otherwise;
    in a config it is refused."""
    sets = tiny_sets()
    records = []
    for out, flag in ((tmp_path / "a", []), (tmp_path / "b", ["--parallel-restarts"])):
        main(["train", "--algo", "pilco", "--env", "pendulum", *sets, "--out", str(out),
              *flag])  # fmt: skip
        cell = out / "cells" / "pendulum-pilco-pi-seed0"
        records.append(json.loads((cell / "train.json").read_text()))
        records[-1]["policy"] = PiPILCO.load(cell / "model.zip").policy.state_dict()
    plain, parallel = records
    assert plain["config"] == parallel["config"]
    assert all(torch.equal(v, parallel["policy"][k]) for k, v in plain["policy"].items())
    assert [row["parallel_restarts"] for row in parallel["history"]] == [True, True]
    assert not any(row["parallel_restarts"] for row in plain["history"])
    assert [row.get("predicted_return") for row in plain["history"]] == [
        row.get("predicted_return") for row in parallel["history"]
    ]
    with pytest.raises(SystemExit, match=r"model\.parallel_restarts is not a config setting"):
        main(["train", "--algo", "pilco", "--env", "pendulum", "--set",
              "model.parallel_restarts=true", "--out", str(tmp_path / "c")])  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--algo", "dqn", "--env", "pendulum"], "unknown algorithm 'dqn'"),
        (["train", "--algo", "pilco", "--env", "acrobot"], "unknown system 'acrobot'"),
        (
            ["train", "--algo", "pilco", "--env", "pendulum", "--variant", "dr"],
            "unknown pilco variant 'dr'",
        ),
        (
            ["train", "--algo", "pilco", "--env", "pendulum", "--set", "model.horizn=3"],
            r"unknown PiPILCO parameter\(s\) \['horizn'\]",
        ),
    ],
)
def test_bad_names_fail_before_work(tmp_path, args, message):
    with pytest.raises(SystemExit, match=message):
        main([*args, "--out", str(tmp_path / "runs")])
    assert not (tmp_path / "runs" / "cells").exists()


def test_grid_outside_valid_range():
    from benchmarks.grids import make_grid

    with pytest.raises(ValueError, match="valid range"):
        make_grid("pi_mdp/CartpoleSwingup-v0", "length", low=0.01, high=20.0)
    with pytest.raises(ValueError, match="unknown grid"):
        make_grid("pi_mdp/Pendulum-v0", "gravity")


def test_a_grid_outside_the_env_range_is_refused_by_the_study(tmp_path, monkeypatch):
    from pi_mdp.envs.pendulum import ContextualPendulumEnv

    # an env whose valid pole lengths stop short of the grid's 1.5 x nominal
    narrow = {**ContextualPendulumEnv.context_range, "l": (0.1, 1.2)}
    monkeypatch.setattr(ContextualPendulumEnv, "context_range", narrow)
    with pytest.raises(SystemExit, match=r"eval.grids 'mass_length' on pendulum: .*valid range"):
        main(["reproduce", "--config", str(tiny_study(tmp_path)), "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()


def test_study_with_unknown_key(tmp_path):
    path = tmp_path / "study_bad.yaml"
    path.write_text(yaml.safe_dump({"systems": ["pendulum"], "algos": {}, "evaluation": {}}))
    with pytest.raises(ConfigError, match="unknown key"):
        study_config(path)


@pytest.mark.slow  # starts a Ray instance (~30 s); the default suite checks how it is started
def test_ray_executor_on_a_local_instance(tmp_path):
    ray = pytest.importorskip("ray")
    study = study_config(tiny_study(tmp_path, grids=("length",)))
    root = tmp_path / "study"
    prepare_root(root, study)
    cells = cells_of(study)
    node_ips = []

    def on_done(key):  # the instance is up while cells finish: its node is the loopback
        node_ips.append(ray._private.worker.global_worker.node.node_ip_address)

    done = run_sweep(cells, study, root, workers=2, executor="ray", on_done=on_done)
    assert sorted(done) == sorted(c.key for c in cells)
    assert all((root / "cells" / c.key / "eval_length.json").exists() for c in cells)
    assert node_ips and set(node_ips) == {"127.0.0.1"}


def test_the_local_ray_instance_listens_on_the_loopback_only(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    from ray._private import ray_constants

    seen = {}

    class StartedError(Exception):
        pass

    def fake_init(**kwargs):
        seen.update(kwargs, env=os.environ.get(executors._RAY_CLUSTER_ENV))
        seen["cluster"] = ray_constants.ENABLE_RAY_CLUSTER
        raise StartedError

    monkeypatch.setattr(ray, "init", fake_init)
    monkeypatch.delenv(executors._RAY_CLUSTER_ENV, raising=False)
    study = study_config(tiny_study(tmp_path, grids=("length",)))
    with pytest.raises(StartedError):
        run_sweep(cells_of(study), study, tmp_path / "study", executor="ray")
    assert seen["_node_ip_address"] == "127.0.0.1" and seen["include_dashboard"] is False
    assert seen["env"] == "0" and seen["cluster"] is False  # Ray's single-machine mode
    assert executors._RAY_CLUSTER_ENV not in os.environ  # restored
    assert ray_constants.ENABLE_RAY_CLUSTER is not False or sys.platform in ("win32", "darwin")


def test_only_filters_cells_and_rejects_unknown_fields(tmp_path):
    study = study_config(tiny_study(tmp_path, seeds=(0, 1)))
    cells = cells_of(study, {"variant": "pi", "seed": "1"})
    assert [c.key for c in cells] == ["pendulum-pilco-pi-seed1"]
    with pytest.raises(ConfigError, match="--only takes"):
        cells_of(study, {"colour": "red"})


def test_a_cell_trained_with_another_config_is_refused(tmp_path):
    study = study_config(tiny_study(tmp_path, grids=("length",)))
    root = tmp_path / "study"
    prepare_root(root, study)
    cell = cells_of(study)[0]
    sweep_module.run_cell(cell, study, str(root))
    changed = json.loads(json.dumps(study))
    changed["overrides"]["pilco"]["pendulum"]["model"]["horizon"] = 6
    with pytest.raises(ConfigError, match="another config"):
        sweep_module.run_cell(cell, changed, str(root))


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    task_dir = f"/proc/{pid}/task"
    try:
        for task in os.listdir(task_dir):
            with open(f"{task_dir}/{task}/children") as fh:
                kids |= {int(k) for k in fh.read().split()}
    except (FileNotFoundError, ProcessLookupError):
        pass
    return kids


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_stops_the_workers_and_keeps_no_half_cell(tmp_path):
    # long enough cells that both workers are mid-training when the sweep is killed
    path = tiny_study(tmp_path, grids=("length",))
    study = yaml.safe_load(path.read_text())
    study["overrides"]["pilco"]["pendulum"]["train"] = {"max_episodes": 200}
    path.write_text(yaml.safe_dump(study))
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "benchmarks", "reproduce", "--config", str(path)]
    proc = subprocess.Popen(
        [*cmd, "--out", str(out), "--workers", "2"],
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group, killed whatever the test's outcome
    )
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 120
        cells = out / "cells"
        while time.monotonic() < deadline and proc.poll() is None:
            workers |= _children(proc.pid)
            started = [c for c in cells.glob("*") if any(c.rglob("events.out.tfevents*"))]
            if len(started) == 2:
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert len(workers) >= 2
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "sweep workers outlived the sweep"
        assert not list(cells.glob("*/train.json"))  # nothing half-done looks finished
    finally:
        with contextlib.suppress(ProcessLookupError):  # the sweep and all its workers
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_a_second_report_waits_for_the_first(tmp_path, capsys):
    from benchmarks.report import write_report

    (tmp_path / ".locks").mkdir()
    (tmp_path / "cells").mkdir()  # an empty study
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from filelock import FileLock\n"
            "lock = FileLock(sys.argv[1])\n"
            "lock.acquire()\n"
            "print('held', flush=True)\n"
            "time.sleep(1.5)\n",
            str(tmp_path / ".locks" / "report.lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        start = time.perf_counter()
        write_report(tmp_path, "test", figures=False)
        waited = time.perf_counter() - start
    finally:
        holder.wait(timeout=10)
    assert waited >= 1.0  # it waited for the holder instead of writing alongside it
    assert "waiting for another process writing this report" in capsys.readouterr().err
    assert (tmp_path / "report" / "summary.md").exists()


def test_train_pilco_trains_and_evaluates_at_a_given_context(tmp_path):
    from benchmarks.registry import algo_config
    from benchmarks.train import train_pilco

    cfg = algo_config("pilco", "pendulum", TINY_PILCO)
    cfg["eval"]["steps"] = 20
    context = {"m": 0.6, "l": 1.3, "g": 9.81}
    result = train_pilco("pi_mdp/Pendulum-v0", "pi", 0, cfg, tmp_path / "cell", context=context)
    assert result["context"] == context
    evaluated = result["history"][-1]  # the learned episode's evaluation row
    assert (evaluated["m"], evaluated["l"]) == (0.6, 1.3)
    assert json.loads((tmp_path / "cell" / "train.json").read_text())["context"] == context


def test_reproduce_refuses_trained_cells_of_another_config_before_any_work(tmp_path):
    """A changed YAML must not mix two configs in one headline row: the cells already trained
    are checked against what each would get now, before any cell runs."""
    path = tiny_study(tmp_path, seeds=(0, 1), grids=("length",))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1",
          "--only", "seed=0", "variant=pi"])  # fmt: skip
    study = yaml.safe_load(path.read_text())
    study["overrides"]["pilco"]["pendulum"]["model"]["horizon"] = 6
    path.write_text(yaml.safe_dump(study))
    with pytest.raises(SystemExit, match=r"pendulum-pilco-pi-seed0 \(model.horizon was 5"):
        main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"])
    assert sorted(p.name for p in (root / "cells").iterdir()) == ["pendulum-pilco-pi-seed0"]


def test_a_running_cell_is_neither_deleted_nor_run_twice(tmp_path, capsys):
    """Two sweeps in one folder: the cell another process holds is skipped, not restarted
    (which would delete the other's half-trained files)."""
    study = study_config(tiny_study(tmp_path, grids=("length",)))
    root = tmp_path / "study"
    prepare_root(root, study)
    busy, free = cells_of(study)
    half = root / "cells" / busy.key
    half.mkdir(parents=True)
    (half / "training.log").write_text("another process is writing here")
    with sweep_module.cell_lock(root, busy.key):
        done = run_sweep([busy, free], study, root, workers=1)
        with pytest.raises(ConfigError, match="being run by another process"):
            sweep_module.run_cell(busy, study, str(root))
    assert done == [free.key]
    assert (half / "training.log").exists() and not (half / "train.json").exists()
    assert "skipped" in capsys.readouterr().err


def test_evaluate_refuses_another_protocol_than_the_results_or_the_study(tmp_path):
    path = tiny_study(tmp_path, grids=("length",))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1",
          "--only", "variant=pi"])  # fmt: skip
    cell = root / "cells" / "pendulum-pilco-pi-seed0"
    # the study's own protocol (2 episodes, seed 1): accepted, the results are read back
    study_eval = study_config(path)["eval"]
    sweep_module.evaluate_cell(cells_of(study_config(path))[1], cell, study_config(path))
    with pytest.raises(
        SystemExit, match=r"protocol is n_episodes=2, seed=1.*pass --episodes 2 --seed 1"
    ):
        main(["evaluate", str(cell), "--grids", "length", "--episodes", "5", "--seed", "7"])
    other = {"eval": {**study_eval, "n_episodes": 3}}
    with pytest.raises(ConfigError, match=r"eval_length.json was evaluated with n_episodes=2"):
        sweep_module.evaluate_cell(cells_of(study_config(path))[1], cell, other)


def test_evaluate_with_an_estimated_context_keeps_the_estimates(tmp_path):
    """--context estimated on a Π-PILCO cell: a separate file, the estimates after 10 and 20
    steps for every context and episode, and a natural cell refused by name."""
    path = tiny_study(tmp_path, grids=("mass_length", "length"))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"])
    cells = cells_of(study_config(path))
    natural, pi = (c for c in cells if c.variant in ("natural", "pi"))
    folder = root / "cells" / pi.key
    done = sweep_module.evaluate_cell(pi, folder, study_config(path), context="estimated")
    record = json.loads((folder / "estimated_mass_length.json").read_text())
    assert record == done["mass_length"] and record["meta"]["context"] == "estimated"
    assert record["wall_seconds"] > 0 and "(" in record["cpu"]
    assert record["estimator"]["estimate"] == ["m", "l"]
    assert record["estimator"]["fixed_at_nominal"] == ["g"]
    assert sorted(record["estimates"]) == ["10", "20"]
    estimates = decode_array(record["estimates"]["20"])
    assert estimates.shape == (len(record["rows"]), 2, 3)
    assert np.all(estimates[..., 2] == 10.0)  # g held at the nominal value
    assert (folder / "eval_mass_length.json").exists()  # the measured evaluation is untouched
    # the report's error of the Φ_Π scales: the time scale √(l/g) and the torque scale m·g·l
    names = record["context_names"]
    est = {k: estimates[..., i].astype(float) for i, k in enumerate(names)}
    true = {k: np.array([r[k] for r in record["rows"]])[:, None] for k in names}
    time_error = np.abs(np.sqrt(est["l"] / est["g"] * true["g"] / true["l"]) - 1)
    torque = true["m"] * true["g"] * true["l"] / (est["m"] * est["g"] * est["l"])
    np.testing.assert_allclose(
        scale_errors(record), np.maximum(time_error, np.abs(torque - 1)), rtol=1e-6
    )
    write_report(root, "test")
    data = json.loads((root / "report" / "estimation_pendulum.json").read_text())
    assert sorted(data["grids"]) == ["length", "mass_length"]
    entry = data["grids"]["length"]["groups"]["pilco"]
    assert entry["seeds"] == [0]
    assert (entry["baseline"], entry["baseline_seeds"]) == ("natural", 1)  # needs no context
    natural_record = json.loads((root / "cells" / natural.key / "eval_length.json").read_text())
    assert entry["baseline_mean_strict"] == pytest.approx(
        np.mean([r["success_strict"] for r in natural_record["rows"]])
    )
    assert set(entry["solved_seeds"]) <= {0}
    errors = np.median(scale_errors(json.loads((folder / "estimated_length.json").read_text())), 1)
    assert entry["share_within_5pct"] == pytest.approx(np.mean(errors < 0.05))
    assert (root / "report" / "estimation_pendulum.png").exists()
    summary = (root / "report" / "summary.md").read_text()
    assert "## Π policies with the context estimated online" in summary
    assert "| pendulum | length | pilco | 1 |" in summary
    with pytest.raises(ConfigError, match=r"pendulum-pilco-natural-seed0: an estimated context"):
        sweep_module.evaluate_cell(
            natural, root / "cells" / natural.key, study_config(path), context="estimated"
        )
    # the estimator's settings are recorded, and a file made with others is refused
    assert record["estimator"]["time_scaling"] == "linear"  # the pendulum's study setting
    assert (record["estimator"]["dof"], record["estimator"]["model_error"]) == (10.0, 100.0)
    old = {**record, "estimator": {k: v for k, v in record["estimator"].items() if k != "dof"}}
    (folder / "estimated_mass_length.json").write_text(json.dumps(old))
    with pytest.raises(
        ConfigError, match=r"estimated with dof='\(not recorded\)', not today's dof=10.0; delete"
    ):
        sweep_module.evaluate_cell(pi, folder, study_config(path), context="estimated")


def test_reproduce_with_the_estimated_context_option(tmp_path):
    """--estimated-context also evaluates the Π cells with the context estimated online, never
    the natural ones; a study folder evaluated without it takes it later (resume: only the
    missing files are made) and keeps it in study.json."""
    path = tiny_study(tmp_path, grids=("length",))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"])
    pi, natural = (root / "cells" / f"pendulum-pilco-{v}-seed0" for v in ("pi", "natural"))
    assert not (pi / "estimated_length.json").exists()
    stamp = (pi / "eval_length.json").stat().st_mtime_ns
    args = ["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"]
    main([*args, "--estimated-context"])
    record = json.loads((pi / "estimated_length.json").read_text())
    assert record["meta"]["context"] == "estimated"
    assert record["estimator"]["skip_uninformative"] is True
    assert not (natural / "estimated_length.json").exists()
    assert (pi / "eval_length.json").stat().st_mtime_ns == stamp  # not evaluated again
    assert json.loads((root / "study.json").read_text())["eval"]["estimated_context"] is True
    main(args)  # without the option: the folder's study keeps it, nothing to do


def test_a_study_estimates_the_context_on_the_grids_it_names_for_each_system(tmp_path):
    """``eval.estimated_context`` as a mapping: the Π cells of a system are evaluated with the
    estimated context on that system's listed grids only."""
    path = tiny_study(tmp_path, grids=("length", "mass"))
    study = yaml.safe_load(path.read_text())
    study["eval"]["estimated_context"] = {"pendulum": ["mass"]}
    path.write_text(yaml.safe_dump(study))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"])
    pi = root / "cells" / "pendulum-pilco-pi-seed0"
    assert (pi / "estimated_mass.json").exists()
    assert not (pi / "estimated_length.json").exists()
    assert not (root / "cells" / "pendulum-pilco-natural-seed0" / "estimated_mass.json").exists()
    saved = json.loads((root / "study.json").read_text())["eval"]["estimated_context"]
    assert saved == {"pendulum": ["mass"]}


def test_two_studies_estimated_grids_join():
    from benchmarks.study import merge_studies

    base = {
        "systems": ["pendulum", "cartpole"],
        "algos": {"pilco": {"variants": ["pi"], "seeds": [0]}},
        "eval": {"n_episodes": 2, "seed": 1, "steps": 20, "grids": ["length", "mass"]},
        "overrides": {},
    }

    def with_estimated(value):
        return {**base, "eval": {**base["eval"], "estimated_context": value}}

    a = with_estimated({"pendulum": ["length"]})
    b = with_estimated({"pendulum": ["mass"], "cartpole": ["length"]})
    joined = merge_studies(a, b, "study.json")["eval"]["estimated_context"]
    assert joined == {"pendulum": ["length", "mass"], "cartpole": ["length"]}
    assert merge_studies(a, with_estimated(True), "study.json")["eval"]["estimated_context"]
    assert "estimated_context" not in merge_studies(base, base, "study.json")["eval"]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s["eval"].update(grids=["masslength"]), r"unknown grid 'masslength'"),
        (
            lambda s: s["eval"].update(estimated_context="yes"),
            r"eval.estimated_context must be true, false or a mapping of systems to grids, "
            r"got 'yes'",
        ),
        (
            lambda s: s["eval"].update(estimated_context={"cartpole": ["length"]}),
            r"eval.estimated_context names the system 'cartpole', which is not among the "
            r"study's systems \['pendulum'\]",
        ),
        (
            lambda s: s["eval"].update(estimated_context={"pendulum": ["length_fixed"]}),
            r"eval.estimated_context.pendulum must be a list of the study's grids "
            r"\['mass_length', 'length', 'mass'\], got \['length_fixed'\]",
        ),
        (lambda s: s["eval"].update(n_episodes=0), r"eval.n_episodes must be a positive"),
        (lambda s: s["eval"].update(steps=-1), r"eval.steps must be a positive"),
        (lambda s: s.pop("eval"), r"missing key\(s\) \['eval'\]"),
        (lambda s: s.pop("systems"), r"missing key\(s\) \['systems'\]"),
        (lambda s: s["algos"]["pilco"].pop("seeds"), r"algos.pilco must hold variants and seeds"),
        (
            lambda s: s["algos"].update(pilco={"variant": ["pi"], "seeds": [0]}),
            r"algos.pilco must hold variants and seeds",
        ),
        (lambda s: s["algos"]["pilco"].update(seeds=[0.5]), r"seeds must be a non-empty list"),
        (
            lambda s: s["overrides"]["pilco"]["pendulum"]["model"].update(horizon="abc"),
            r"overrides.pilco.pendulum: model: horizon must be a positive integer, got 'abc'",
        ),
        (
            lambda s: s["overrides"]["pilco"]["pendulum"]["train"].update(max_episodes=0),
            r"train.max_episodes must be a positive integer",
        ),
    ],
)
def test_bad_study_values_fail_before_any_work(tmp_path, edit, message):
    path = tiny_study(tmp_path)
    study = yaml.safe_load(path.read_text())
    edit(study)
    path.write_text(yaml.safe_dump(study))
    with pytest.raises(SystemExit, match=message):
        main(["reproduce", "--config", str(path), "--out", str(tmp_path / "runs")])
    assert not (tmp_path / "runs").exists()


def test_a_bad_set_value_fails_before_the_folder_is_touched(tmp_path):
    out = tmp_path / "runs"
    with pytest.raises(SystemExit, match="horizon must be a positive integer, got 'abc'"):
        main(["train", "--algo", "pilco", "--env", "pendulum", "--set", "model.horizon=abc",
              "--out", str(out)])  # fmt: skip
    assert not out.exists()


def test_typos_in_paths_and_filters_are_errors(tmp_path):
    with pytest.raises(SystemExit, match="not a study folder"):
        main(["report", str(tmp_path / "typo")])
    assert not (tmp_path / "typo").exists()
    with pytest.raises(SystemExit, match=r"matches no cell.*algo in \['pilco'\]"):
        main(["reproduce", "--config", str(tiny_study(tmp_path)), "--out", str(tmp_path / "r"),
              "--only", "algo=pilcoo"])  # fmt: skip


def test_oracle_trains_at_each_context_resumes_and_reports(tmp_path, monkeypatch):
    from benchmarks.oracle import load_oracle, oracle_runs, run_oracle

    root = tmp_path / "study"
    names = [name for name, *_ in oracle_runs("pendulum", points=2)]
    assert names == [
        "pendulum-m0.50-l0.50-seed0",
        "pendulum-m0.50-l1.50-seed0",
        "pendulum-m1.50-l0.50-seed0",
        "pendulum-m1.50-l1.50-seed0",
    ]
    sets = [f"{s}.{k}={json.dumps(v)}" for s, sec in TINY_PILCO.items() for k, v in sec.items()]
    main(["oracle", "--env", "pendulum", "--points", "2", "--out", str(root),
          *[a for pair in sets for a in ("--set", pair)]])  # fmt: skip
    records = [json.loads((root / "oracle" / n / "train.json").read_text()) for n in names]
    # each run trained and was evaluated at its own context, not the nominal one
    assert [(r["context"]["m"], r["context"]["l"]) for r in records] == [
        (0.5, 0.5), (0.5, 1.5), (1.5, 0.5), (1.5, 1.5)
    ]  # fmt: skip
    oracle = load_oracle(root, "pendulum")
    assert oracle["n_runs"] == 4 and oracle["strict"].shape == (2, 2)
    assert oracle["strict"][1, 0] == records[2]["final_success_strict"]
    summary = (root / "report" / "summary.md").read_text()
    assert "## Oracle: PILCO trained at each context" in summary
    assert (root / "report" / "oracle_pendulum.png").exists()
    # resumed: no run is trained again (any training would call learn)
    from pi_pilco import PiPILCO

    def no_training(*args, **kwargs):
        raise AssertionError("a finished oracle run was trained again")

    monkeypatch.setattr(PiPILCO, "learn", no_training)
    override = {s: dict(sec) for s, sec in TINY_PILCO.items()}
    reported = []  # the progress callback: a run finished before this call is not counted again
    again = run_oracle("pendulum", root, points=2, override=override, on_done=reported.append)
    assert [r["context"] for r in again] == [r["context"] for r in records]
    assert reported == []
    with pytest.raises(ConfigError, match="another config"):
        run_oracle("pendulum", root, points=2, override={"model": {"horizon": 7}})


def test_the_time_scaled_oracle_stretches_horizon_and_episodes_with_the_pole(tmp_path):
    from benchmarks.oracle import load_oracle, run_oracle, time_scaled_config

    cfg = {"model": {"horizon": 40, "action_repeat": 2, "episode_steps": 80}, "train": {}}
    # l = 1.5 l0: the natural period grows by sqrt(1.5) = 1.22
    assert time_scaled_config(cfg, 1.5**0.5)["model"] == {
        "horizon": 49,
        "action_repeat": 2,
        "episode_steps": 98,
    }
    assert time_scaled_config(cfg, 1.0) == cfg
    override = {s: dict(sec) for s, sec in TINY_PILCO.items()}
    records = run_oracle("pendulum", tmp_path, points=2, override=override, time_scaled=True)
    horizons = [r["config"]["model"]["horizon"] for r in records]
    assert horizons == [4, 6, 4, 6]  # TINY_PILCO's 5 steps x sqrt(0.5) and x sqrt(1.5)
    assert load_oracle(tmp_path, "pendulum", "oracle_time_scaled")["n_runs"] == 4
    assert load_oracle(tmp_path, "pendulum") is None  # the plain oracle is another folder


def test_pilco_stops_on_held_out_start_states_and_logs_the_test(tmp_path):
    """``train.stop_seed`` draws the stopping test's start states apart from the evaluation's;
    absent, they are the evaluation's (the committed study). The test's strict success lands
    in TensorBoard at the step of the episode it follows."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from benchmarks.registry import algo_config
    from benchmarks.train import train_pilco

    runs = {}
    for name, extra in (("eval_seed", {}), ("held_out", {"stop_seed": 7})):
        over = {**TINY_PILCO, "train": {**TINY_PILCO["train"], **extra}}
        cfg = algo_config("pilco", "pendulum", over)
        if name == "eval_seed":
            del cfg["train"]["stop_seed"]  # the configs set one; absent, the evaluation's
        cfg["eval"]["steps"] = 20
        folder = tmp_path / name
        runs[name] = train_pilco("pi_mdp/Pendulum-v0", "pi", 0, cfg, folder, tensorboard=True)
    assert runs["eval_seed"]["stop_seed"] == runs["eval_seed"]["config"]["eval"]["seed"]
    assert runs["held_out"]["stop_seed"] == 7
    a, b = (runs[n]["history"][-1] for n in ("eval_seed", "held_out"))
    keys = ("mean_return", "std_return", "success_paper", "success_strict")
    assert [a[k] for k in keys] != [b[k] for k in keys]  # other start states, same policy
    (run,) = (tmp_path / "held_out" / "tb").iterdir()  # one run, an event file per learn()
    acc = EventAccumulator(str(run))
    acc.Reload()
    logged = acc.Scalars("eval/strict_success_c_train")
    tested = [row for row in runs["held_out"]["history"] if "success_strict" in row]
    assert [e.value for e in logged] == pytest.approx([row["success_strict"] for row in tested])
    # at the step of the episode's own logs (the last episodes': the first ones are random)
    episodes = [e.step for e in acc.Scalars("rollout/episode_return")]
    assert [e.step for e in logged] == episodes[-len(logged) :]


def test_a_bad_stop_seed_is_named(tmp_path):
    with pytest.raises(SystemExit, match=r"train.stop_seed must be an integer >= 0, got -1"):
        main(["train", "--algo", "pilco", "--env", "pendulum", "--set", "train.stop_seed=-1",
              "--out", str(tmp_path / "o")])  # fmt: skip
    assert not (tmp_path / "o").exists()


def test_an_eval_seed_that_the_study_would_replace_is_refused(tmp_path):
    # the cell's evaluation is the study's, so this value would be dropped without a word
    with pytest.raises(SystemExit, match=r"eval.seed=999 differs .*\(12345\).*train.stop_seed"):
        main(["train", "--algo", "pilco", "--env", "pendulum", "--set", "eval.seed=999",
              "--out", str(tmp_path / "o")])  # fmt: skip
    assert not (tmp_path / "o").exists()


def test_the_fixed_radius_sweep_runs_on_the_cartpole_only_and_is_reported(tmp_path):
    """A study grid that exists for one system (the cart-pole's length sweep with the pole's
    radius held at 0.045 m) is evaluated there, skipped on the pendulum without dropping its
    cells from the report, and reported as the radius robustness row and figure."""
    tiny_cartpole = {**TINY_PILCO, "model": {**TINY_PILCO["model"], "episode_steps": 10}}
    study = {
        "systems": ["pendulum", "cartpole"],
        "algos": {"pilco": {"variants": ["pi"], "seeds": [0]}},
        "eval": {
            "n_episodes": 2,
            "seed": 1,
            "steps": 10,
            "grids": ["length", "length_fixed_radius"],
        },
        "overrides": {"pilco": {"pendulum": TINY_PILCO, "cartpole": tiny_cartpole}},
    }
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(study))
    root = tmp_path / "study"
    main(["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"])
    cartpole = root / "cells" / "cartpole-pilco-pi-seed0"
    pendulum = root / "cells" / "pendulum-pilco-pi-seed0"
    record = json.loads((cartpole / "eval_length_fixed_radius.json").read_text())
    assert record["meta"]["env_options"] == {"pole_radius": 0.045}
    assert "env_options" not in json.loads((cartpole / "eval_length.json").read_text())["meta"]
    assert not (pendulum / "eval_length_fixed_radius.json").exists()
    summary = (root / "report" / "summary.md").read_text()
    assert "| pendulum | pi | 0 |" in summary  # the pendulum cell is not dropped
    assert "## Robustness: the cart-pole pole's radius" in summary
    assert (root / "report" / "radius_cartpole.png").exists()
    assert not (root / "report" / "radius_pendulum.png").exists()
    with pytest.raises(SystemExit, match=r"length_fixed_radius applies to .*CartpoleSwingup"):
        main(["evaluate", str(pendulum), "--grids", "length_fixed_radius"])
    study["systems"] = ["pendulum"]
    path.write_text(yaml.safe_dump(study))
    with pytest.raises(SystemExit, match=r"'length_fixed_radius' applies to none of the study"):
        main(["reproduce", "--config", str(path), "--out", str(tmp_path / "other")])


def test_the_cli_offers_every_grid():
    """pi-bench's --grids choices (listed without importing the simulators) are the grids."""
    import argparse

    from benchmarks.cli import build_parser
    from benchmarks.grids import GRIDS

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for command in ("train", "evaluate"):
        grids = next(a for a in sub.choices[command]._actions if a.dest == "grids")
        assert list(grids.choices) == list(GRIDS)


def test_the_incomplete_line_needs_a_study_config_of_its_own(tmp_path):
    """Folders of separate train runs (a merged study.json) and folders without a readable
    study.json have no list of unfinished cells; a study config run as one has."""
    from benchmarks.report import unfinished_cells

    assert unfinished_cells(tmp_path) == (0, [])
    (tmp_path / "study.json").write_text("{not json")
    assert unfinished_cells(tmp_path) == (0, [])
    study = study_config(tiny_study(tmp_path, seeds=(0, 1)))
    (tmp_path / "study.json").write_text(json.dumps(study))
    assert unfinished_cells(tmp_path) == (
        4,
        [
            "pendulum-pilco-natural-seed0",
            "pendulum-pilco-pi-seed0",
            "pendulum-pilco-natural-seed1",
            "pendulum-pilco-pi-seed1",
        ],
    )
    (tmp_path / "study.json").write_text(json.dumps({**study, "pairs": [["pilco", "pendulum"]]}))
    assert unfinished_cells(tmp_path) == (0, [])


def test_results_record_the_cpu_and_torch_kernel_set():
    """PILCO runs are bit-identical only on one kind of CPU, so every results file names it."""
    from pathlib import Path

    from benchmarks._io import machine

    m = machine()
    assert m["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    names = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")]
    if names:  # Linux on x86; elsewhere the platform's processor
        assert m["cpu_model"] == names[0]
    assert isinstance(m["cpu_model"], str) and m["cpu_model"]


def test_a_pinned_mkl_code_path_is_part_of_the_cpu_kind(monkeypatch):
    """MKL_CBWR changes MKL's rounding, so the kind of CPU that a run records names it."""
    from benchmarks._io import cpu_kind, machine

    monkeypatch.delenv("MKL_CBWR", raising=False)
    plain = cpu_kind()
    assert "MKL_CBWR" not in plain and machine()["mkl_cbwr"] is None
    monkeypatch.setenv("MKL_CBWR", "AVX2")
    assert cpu_kind() == plain[:-1] + ", MKL_CBWR=AVX2)"
    assert machine()["mkl_cbwr"] == "AVX2"


def _capability_after_importing_benchmarks(env: dict[str, str]) -> str:
    import subprocess
    import sys

    code = "import benchmarks, torch; print(torch.backends.cpu.get_cpu_capability())"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    return proc.stdout.strip()


def test_pi_bench_pins_torch_kernels_to_avx2_unless_told_otherwise():
    """Importing benchmarks before torch pins the AVX2 kernel set where the CPU has AVX2 and
    FMA; a set chosen in the environment is left alone."""
    import os

    from benchmarks._io import cpu_flags

    if not {"avx2", "fma"} <= cpu_flags():
        pytest.skip("the pin applies to x86-64 CPUs with AVX2 and FMA")
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    assert _capability_after_importing_benchmarks(env) == "AVX2"
    assert (
        _capability_after_importing_benchmarks({**env, "ATEN_CPU_CAPABILITY": "default"})
        == "DEFAULT"
    )
