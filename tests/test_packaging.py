"""What installs and starts without the training side: the runtime (envs, recorders, estimator, export) imports no
torch, ``vvenv --help`` and the commands that never simulate print no pybullet banner, ``vvenv train`` without
torch names the extra to install; the ``vvenv train`` flags are the ``TrainArgs`` fields; the one Markdown table
writer of ``train/``."""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import MISSING, fields
from pathlib import Path

import pytest

from train.config import FEATURE_FLAGS, PAPER_FEATURES, SHIPPED_FEATURES, TrainArgs, add_arguments, from_namespace
from train.markdown import row, ruler, table
from vvenv.errors import UnknownNameError
from vvenv.estimation.features import FeatureSpec

ROOT = Path(__file__).resolve().parent.parent
BANNER = "pybullet build time"
TRAIN_ONLY = ("torch", "sklearn")  # what `pip install vvenv` leaves out (the train extra)


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *(["-c", code] if code else []), *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_the_runtime_imports_no_training_package():
    """Importing vvenv, its envs (and making one), the recorders, the estimator and its export loads neither torch
    nor scikit-learn (checked in a fresh interpreter's sys.modules)."""
    code = (
        "import sys\n"
        "import gymnasium as gym\n"
        "import vvenv, vvenv.envs, vvenv.envs.wrappers, recorders, vvenv.logs, vvenv.estimation\n"
        "import vvenv.estimation.export, train.online_eval, vvenv.cli\n"
        "gym.make('vvenv/StepSteer-v0', estimator='default').reset(seed=0)\n"
        f"print([m for m in {TRAIN_ONLY!r} if m in sys.modules])\n"
    )
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("argv", [["--help"], ["export", "--help"], ["train", "--help"], ["evaluate", "--help"]])
def test_help_prints_no_pybullet_banner(argv):
    """``vvenv --help`` and the help of commands that never simulate: the usage, nothing of pybullet's banner
    (stdout and stderr)."""
    done = _python("", "-m", "vvenv.cli", *argv)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: vvenv")
    assert BANNER not in done.stdout + done.stderr


def test_export_runs_without_the_physics_engine(tmp_path):
    """``vvenv export`` never simulates: it writes the C of the default (the rear-axle filter) and of the networks
    without importing pybullet (no banner; the vehicle loader is vvenv.estimation.vehicle_file, not the
    recorders)."""
    for model, files in (("default", ("vvenv_rear_axle.h", "vvenv_rear_axle.c")),
                         ("fnn", ("vvenv_estimator.h", "vvenv_estimator.c"))):  # fmt: skip
        out = tmp_path / model
        done = _python(
            "", "-m", "vvenv.cli", "export", "--model", model, "--format", "c", "--vehicle", "pickup_truck", "--out",
            str(out),
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert BANNER not in done.stdout + done.stderr
        assert all((out / name).exists() for name in files)


def test_estimate_help_still_lists_the_csv_columns():
    """The estimate command's own help builds its full epilog (the CSV columns from ``vvenv.logs``)."""
    from vvenv.logs import columns_help

    done = _python("", "-m", "vvenv.cli", "estimate", "--help")
    assert done.returncode == 0, done.stderr
    assert columns_help() in done.stdout


def test_train_without_torch_names_the_extra():
    """With torch not importable, ``vvenv train`` exits 2 with one line that names ``pip install 'vvenv[train]'``
    (no traceback); the parser and ``--help`` still work."""
    block = (
        "import sys\n"
        "class NoTorch:  # as if torch were not installed\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'torch':\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "from vvenv.cli import main\n"
    )
    done = _python(block + "sys.exit(main(['train', '--data', 'nowhere', '--out', 'model']))")
    assert done.returncode == 2, done.stderr
    assert "pip install 'vvenv[train]'" in done.stderr and "Traceback" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if not line.startswith(BANNER)]  # training loads pybullet
    assert len(lines) == 1 and lines[0].startswith("error: ")
    helped = _python(block + "sys.exit(main(['train', '--help']))")
    assert helped.returncode == 0 and "--samples-per-epoch" in helped.stdout


def test_the_runtime_requirements_leave_training_out():
    """pyproject: the runtime dependencies hold no torch or scikit-learn; the train extra holds both, and dev
    installs the train extra."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = [d.split(">")[0].split("=")[0].split("[")[0].strip() for d in project["dependencies"]]
    assert not {"torch", "scikit-learn"} & set(names)
    extras = project["optional-dependencies"]
    assert {d.split(">")[0] for d in extras["train"]} >= {"torch", "scikit-learn"}
    assert "vvenv[train]" in extras["dev"]


# ------------------------------------------------------------------------------------------ vvenv train flags
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser


def test_train_flags_default_to_the_dataclass():
    """No option given: the TrainArgs of the dataclass's defaults (the shipped features included)."""
    args = from_namespace(_parser().parse_args(["--data", "a", "b", "--out", "m"]))
    assert args == TrainArgs(data=["a", "b"], out="m")
    assert args.features == SHIPPED_FEATURES == FeatureSpec(kinematic=True, residual=True)


def test_every_train_field_is_a_flag_with_its_help():
    """One option per TrainArgs field and per feature flag, each with help text; the options of earlier versions
    keep their names."""
    options = {a.dest: a for a in _parser()._actions if a.dest != "help"}
    names = {f.name for f in fields(TrainArgs) if f.name != "features"} | set(FEATURE_FLAGS) | {"paper"}
    assert set(options) == names
    assert all(a.help for a in options.values())
    for dest, flag in {
        "filter_inputs": "--raw",
        "symmetric": "--asymmetric",
        "robust_scaling": "--max-scaling",
        "normalized": "--no-normalization",
        "kinematic": "--no-kinematic",
        "residual": "--no-residual",
        "axle_stiffness": "--axle-stiffness",
        "samples_per_epoch": "--samples-per-epoch",
    }.items():
        assert options[dest].option_strings == [flag]
    for f in fields(TrainArgs):
        if f.name != "features" and f.default is not MISSING and not isinstance(f.default, bool):
            assert options[f.name].default == (list(f.default) if isinstance(f.default, tuple) else f.default)


def test_train_flags_set_what_they_name():
    argv = ["--data", "d", "--out", "m", "--epochs", "3", "--lr", "0.01", "--q", "4", "--raw", "--physics"]
    argv += ["--asymmetric", "--baselines", "gru", "--exclude-vehicles", "escalade", "--no-progress"]
    args = from_namespace(_parser().parse_args(argv))
    assert args == TrainArgs(
        data=["d"], out="m", epochs=3, lr=0.01, symmetric=False, baselines=("gru",), progress=False,
        exclude_vehicles=("escalade",), features=FeatureSpec(q=4, filter_inputs=False, kinematic=True, residual=True,
                                                               physics=True),
    )  # fmt: skip
    paper = from_namespace(_parser().parse_args(["--data", "d", "--out", "m", "--paper"]))
    assert paper == TrainArgs(data=["d"], out="m").replace(**PAPER_FEATURES)
    assert paper.features == FeatureSpec() and not paper.robust_scaling  # the paper's Eqs. (3), (4), (7)


def test_an_unknown_baseline_is_refused_with_the_valid_names():
    with pytest.raises(UnknownNameError, match="valid baselines: cnn, gru, rnn"):
        from_namespace(_parser().parse_args(["--data", "d", "--out", "m", "--baselines", "obs"]))


def test_training_json_args_keep_their_flat_keys():
    """``to_dict`` writes the keys training.json has always had (model folders stay readable both ways), and
    ``from_dict`` reads them back."""
    args = TrainArgs(data=["d"], out="m").replace(history=2, physics=True, augment=1)
    stored = args.to_dict()
    assert list(stored) == [
        "data", "out", "seed", "epochs", "patience", "samples_per_epoch", "layers", "width", "slope", "l2",
        "dropout", "lr", "batch", "q", "history", "normalized", "filter_inputs", "kinematic", "residual",
        "axle_stiffness", "physics", "symmetric", "robust_scaling", "augment", "test_share", "validation_share",
        "window", "baselines", "progress", "exclude_vehicles",
    ]  # fmt: skip
    assert stored["history"] == 2 and stored["physics"] is True and stored["baselines"] == ["rnn", "gru", "cnn"]
    assert TrainArgs.from_dict(stored) == args
    # a model folder from before the EKF observer left the tables still reads ("obs" is dropped)
    assert TrainArgs.from_dict({**stored, "baselines": ["obs", "rnn", "gru", "cnn"]}) == args
    with pytest.raises(TypeError):
        args.replace(no_such_field=1)


# ------------------------------------------------------------------------------------------ Markdown tables
def test_markdown_table():
    assert table(["a", "b"], [(1, "x"), (2.5, None)]) == ["| a | b |", "|---|---|", "| 1 | x |", "| 2.5 | None |"]
    assert ruler(3, "lrr") == "|---|---:|---:|"
    assert row(["x", 1]) == "| x | 1 |"
    with pytest.raises(ValueError, match="names 2 columns"):
        ruler(3, "lr")
