"""Faults and bad input end in one line ``pi-bench: error: ...`` and leave nothing half-written."""

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_cli import tiny_study

from benchmarks import _io
from benchmarks.cells import Cell
from benchmarks.cli import main
from benchmarks.locks import cell_lock
from benchmarks.registry import ConfigError

PAPER = Path(__file__).resolve().parent.parent / "benchmarks" / "results" / "paper"


def error_of(argv):
    """The message ``main(argv)`` exits with (asserted to be one line)."""
    with pytest.raises(SystemExit) as info:
        main(argv)
    message = str(info.value.code)
    assert message.startswith("pi-bench: error: ") and "\n" not in message, message
    return message


@pytest.mark.parametrize(
    ("pair", "message"),
    [
        ("learning_rate=fast", "learning_rate='fast' must be a number"),
        ("batch_size=abc", "batch_size='abc' must be an integer"),
        ("gamma=[1,2]", r"gamma=[1, 2] must be a number"),
        ("ent_coef=auto_x", "SAC rejects it: ValueError"),
    ],
)
def test_a_wrongly_typed_sb3_value_fails_before_anything_is_written(tmp_path, pair, message):
    out = tmp_path / "runs"
    argv = ["train", "--algo", "sac", "--env", "pendulum", "--variant", "natural", "--out"]
    text = error_of([*argv, str(out), "--set", pair])
    assert "overrides.sac.pendulum" in text and message in text
    assert not out.exists()  # so the corrected command is not refused


TRAIN = ["train", "--algo", "pilco", "--env", "pendulum"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([*TRAIN, "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        ([*TRAIN, "--episodes", "0"], "--episodes must be a positive integer, got 0"),
        (["evaluate", "nowhere", "--episodes", "-1"], "--episodes must be a positive integer"),
        (["evaluate", "nowhere", "--seed", "-3"], "--seed must be an integer >= 0, got -3"),
        ([*TRAIN, "--set", "model.horizon=[1,"], "'model.horizon=[1,': the value is not valid"),
    ],
)
def test_bad_options_name_the_option_and_the_value(tmp_path, argv, message):
    assert message in error_of(
        [*argv, "--out", str(tmp_path / "o")] if argv[0] == "train" else argv
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s["eval"].update(grids=[{"mass_length": 1}]), "unknown grid {'mass_length': 1}"),
        (lambda s: s["eval"].update(grids={"mass_length": 1}), "eval.grids must be a list"),
        (lambda s: s.update(systems=[{"pendulum": 1}]), "unknown system {'pendulum': 1}"),
        (lambda s: s["algos"]["pilco"].update(variants=[["pi"]]), "algos.pilco: unknown pilco"),
        (
            lambda s: s["overrides"].update(pilco={"pendulum": [1]}),
            "pilco.pendulum must be a mapping",
        ),
    ],
)
def test_a_mapping_where_a_name_belongs_is_named(tmp_path, edit, message):
    path = tiny_study(tmp_path)
    study = yaml.safe_load(path.read_text())
    edit(study)
    path.write_text(yaml.safe_dump(study))
    text = error_of(["reproduce", "--config", str(path), "--out", str(tmp_path / "runs")])
    assert message in text and "study_tiny.yaml" in text
    assert not (tmp_path / "runs").exists()


def test_broken_yaml_names_the_file_and_line(tmp_path):
    path = tmp_path / "study_broken.yaml"
    path.write_text("systems: [pendulum\nalgos: {}\n")
    text = error_of(["reproduce", "--config", str(path), "--out", str(tmp_path / "runs")])
    assert f"{path}:2: not valid YAML: expected ','" in text


def test_os_errors_end_in_one_line_naming_the_path(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    text = error_of(
        ["train", "--algo", "pilco", "--env", "pendulum", "--out", str(blocker / "runs")]
    )
    assert str(blocker) in text
    # a full disk while study.json is written: the error names it, nothing is left behind
    out = tmp_path / "runs"

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(_io.os, "fsync", full)
    text = error_of(["train", "--algo", "pilco", "--env", "pendulum", "--out", str(out)])
    assert text == f"pi-bench: error: {out / 'study.json'}: No space left on device"
    assert [p.name for p in out.iterdir() if p.is_file()] == []


def test_a_read_only_study_folder_ends_in_one_line(tmp_path):
    if os.name != "posix" or os.geteuid() == 0:
        pytest.skip("needs a user that file permissions apply to")
    root = tmp_path / "study"
    (root / "cells").mkdir(parents=True)
    root.chmod(0o555)
    try:
        result = subprocess.run(
            [sys.executable, "-m", "benchmarks", "report", str(root)],
            capture_output=True,
            text=True,
        )
    finally:
        root.chmod(0o755)
    assert result.returncode != 0
    assert result.stderr.strip().count("\n") == 0 and str(root) in result.stderr


def test_stale_temporary_files_are_removed_and_live_ones_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    folder = tmp_path / "cells" / "x"
    folder.mkdir(parents=True)
    stale = folder / f".train.json.tmp-{dead.pid}"
    live = folder / f".eval_mass.json.tmp-{os.getpid()}"
    report = tmp_path / f".report.tmp-{dead.pid}"
    for path in (stale, live):
        path.write_text("half")
    (report / "tb").mkdir(parents=True)
    _io.write_json_atomic(folder / "train.json", {"a": 1})  # its temp file is gone after
    removed = _io.remove_stale_temps(tmp_path)
    assert sorted(removed) == sorted([stale, report])
    assert live.exists() and not stale.exists() and not report.exists()
    assert sorted(p.name for p in folder.iterdir()) == [live.name, "train.json"]


def small_study(tmp_path):
    """Two evaluated PILCO cells of the committed study, in a folder of their own."""
    root = tmp_path / "study"
    for key in ("pendulum-pilco-natural-seed0", "pendulum-pilco-pi-seed0"):
        shutil.copytree(
            PAPER / "cells" / key, root / "cells" / key, ignore=shutil.ignore_patterns("tb")
        )
    study = json.loads((PAPER / "study.json").read_text())
    (root / "study.json").write_text(json.dumps(study))
    return root


def test_a_truncated_pilco_model_is_skipped_and_named(tmp_path, capsys):
    root = small_study(tmp_path)
    main(["report", str(root), "--no-figures"])
    before = (root / "report" / "summary.md").read_text()
    model = root / "cells" / "pendulum-pilco-pi-seed0" / "model.zip"
    model.write_bytes(model.read_bytes()[:1000])
    capsys.readouterr()
    main(["report", str(root)])
    err = capsys.readouterr().err
    assert (
        "pi-bench: warning: skipped cell pendulum-pilco-pi-seed0: model.zip cannot be read" in err
    )
    summary = (root / "report" / "summary.md").read_text()
    assert summary != before and "## Cells left out" in summary
    assert (
        "| pendulum | pilco | natural | 1 |" in summary
        and "| pendulum | pilco | pi |" not in summary
    )
    assert not list(root.glob(".report*"))


def test_a_failing_report_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    root = small_study(tmp_path)
    main(["report", str(root), "--no-figures"])
    files = {p.name: p.read_bytes() for p in (root / "report").iterdir() if p.is_file()}
    import benchmarks.report

    def broken(rows):
        raise RuntimeError("the machine went away")

    monkeypatch.setattr(benchmarks.report, "_markdown_table", broken)
    with pytest.raises(RuntimeError):
        main(["report", str(root), "--no-figures"])
    assert {p.name: p.read_bytes() for p in (root / "report").iterdir() if p.is_file()} == files
    assert not list(root.glob(".report*"))


def test_a_sweep_beside_another_says_the_study_is_incomplete(tmp_path, capsys):
    path = tiny_study(tmp_path, grids=("length",))
    root = tmp_path / "runs"
    argv = ["reproduce", "--config", str(path), "--out", str(root), "--workers", "1"]
    with cell_lock(root, "pendulum-pilco-natural-seed0"):  # another process runs this cell
        text = error_of(argv)
    assert (
        "is incomplete: 1 cell(s) are being run by another process (pendulum-pilco-natural-seed0)"
        in text
    )
    assert (root / "report" / "summary.md").exists()  # the finished cells are reported
    assert "skipped: pendulum-pilco-natural-seed0 is being run" in capsys.readouterr().err


def test_a_cell_key_gives_its_cell_and_a_bad_key_is_named():
    cell = Cell.from_key("cartpole-pilco-pi-seed103")
    assert cell == Cell("cartpole", "pilco", "pi", 103)
    assert Cell.from_key(cell.key) == cell
    for bad, named in (
        ("cartpole-pilco-pi", "is not of the form"),
        ("cartpole-pilco-pi-103", "is not of the form"),
        ("cartpole-pilco-pi-seedx", "is not of the form"),
        ("acrobot-pilco-pi-seed0", "unknown system 'acrobot'"),
    ):
        with pytest.raises(ConfigError, match=named) as err:
            Cell.from_key(bad)
        assert repr(bad) in str(err.value)
