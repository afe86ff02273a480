"""The package's layering (each concept in one place, the runtime independent of training), against the
source tree itself."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import butter

from vvenv.estimation.features import INPUT_SIGNALS, butterworth2

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> set[str]:
    """Every module an ``import`` or ``from ... import`` anywhere in the file names (top level or inside
    functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_runtime_and_recorders_never_import_train():
    """Nothing in vvenv/ or recorders/ imports train/, anywhere (inside functions included, the CLI too: the lab's
    commands come in through the entry-point group vvenv.commands)."""
    offenders = []
    for folder in ("vvenv", "recorders"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            bad = sorted(m for m in _imports(path) if m == "train" or m.startswith("train."))
            if bad:
                offenders.append(f"{rel}: {bad}")
    assert not offenders, offenders


def test_lower_layers_do_not_import_higher_ones():
    """simulator < scenarios < envs; estimation needs only the simulator's vehicle constants and numpy."""
    higher = {
        "simulator": (
            "vvenv.scenarios",
            "vvenv.envs",
            "vvenv.estimation",
            "train.online_eval",
            "vvenv.cli",
            "recorders",
        ),
        "scenarios": ("vvenv.envs", "vvenv.estimation", "train.online_eval", "vvenv.cli", "recorders"),
        "estimation": (
            "vvenv.scenarios",
            "vvenv.envs",
            "train.online_eval",
            "vvenv.cli",
            "recorders",
            "torch",
            "scipy",
        ),
    }
    offenders = []
    for layer, forbidden in higher.items():
        for path in sorted((ROOT / "vvenv" / layer).glob("*.py")):
            bad = sorted(m for m in _imports(path) if m.startswith(forbidden))
            if bad:
                offenders.append(f"{path.relative_to(ROOT)}: {bad}")
    assert not offenders, offenders


def _module_graph() -> dict[str, set[str]]:
    """module -> the project's modules it imports (anywhere in the file), for vvenv/, recorders/ and train/."""
    modules = {}
    for folder in ("vvenv", "recorders", "train"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            modules[name] = path
    graph = {}
    for name, path in modules.items():
        graph[name] = {m for m in _imports(path) if m in modules and m != name}
    return graph


def test_no_module_imports_itself_through_others():
    """The import graph of vvenv/, recorders/ and train/ has no circle (a package importing its own submodules
    from its __init__ aside: that is its face, not a loop)."""
    graph = _module_graph()
    circles = []

    def visit(node, path, seen):
        for nxt in sorted(graph[node]):
            if nxt == path[0] and not path[0].startswith(tuple(p + "." for p in path[1:])):
                face = all(m.startswith(path[0] + ".") or path[0].startswith(m + ".") for m in path[1:])
                if not face:
                    circles.append(path + [nxt])
            elif nxt not in seen:
                seen.add(nxt)
                visit(nxt, path + [nxt], seen)

    for start in sorted(graph):
        visit(start, [start], {start})
    assert not circles, circles[:5]


def test_vvenv_estimate_loads_no_pybullet():
    """vvenv estimate on a CSV log (the parser, the command, the estimate) loads neither pybullet nor the lab."""
    code = (
        "import sys\n"
        "from vvenv.cli import build_parser\n"
        "args = build_parser('estimate').parse_args(['estimate', '--in', 'x.csv', '--out', 'y.csv'])\n"
        "import vvenv.commands.estimate, vvenv.logs\n"
        "bad = [m for m in ('pybullet', 'torch', 'recorders', 'train.pipeline', 'highway_env') if m in sys.modules]\n"
        "print(bad)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_estimation_loads_without_pybullet_torch_or_scipy():
    """The runtime estimator is numpy only: importing it and running a step loads no simulator or trainer."""
    code = (
        "import sys\n"
        "from vvenv.estimation import OnlineEstimator, load_estimator\n"
        "from vvenv.simulator.vehicles import get_vehicle\n"
        "est = OnlineEstimator(load_estimator('fnn'), get_vehicle('midsize_sedan'))\n"
        "est.step(0.0, 0.0, 0.0, 0.0, (50.0, 50.0, 50.0, 50.0))\n"
        "bad = [m for m in ('pybullet', 'torch', 'scipy', 'highway_env', 'mcap') if m in sys.modules]\n"
        "print(bad)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(("cutoff", "rate"), [(10.0, 100.0), (10.0, 200.0), (2.5, 100.0), (40.0, 100.0)])
def test_closed_form_butterworth_equals_scipy(cutoff, rate):
    """The estimator's 2nd-order Butterworth coefficients (bilinear transform with pre-warping, in closed
    form) equal scipy.signal.butter's to rounding (1e-14: a few ulps of coefficients of order 1)."""
    b, a = butterworth2(cutoff, rate)
    b_ref, a_ref = butter(2, cutoff / (rate / 2))
    np.testing.assert_allclose(b, b_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-14)


def test_log_columns_follow_the_estimator_inputs():
    """``vvenv estimate``'s CSV columns are time and then exactly the estimator's input signals, in order."""
    from vvenv.logs import CSV_COLUMNS

    assert tuple(CSV_COLUMNS) == ("time", *INPUT_SIGNALS)


def test_one_version_source():
    """pyproject.toml reads the version from vvenv/__init__.py (no second copy), and the installed
    distribution reports that version."""
    from importlib.metadata import version

    import vvenv

    text = (ROOT / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in text and 'path = "vvenv/__init__.py"' in text
    assert "\nversion = " not in text
    assert version("vvenv") == vvenv.__version__
