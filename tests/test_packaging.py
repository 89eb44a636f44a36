"""Packaging and the import boundaries of DESIGN.md."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
    return set(out.stdout.split())


def test_estimators_do_not_import_mujoco_or_gymnasium():
    mods = _modules_after_import("toa5g.estimators")
    assert not {"mujoco", "gymnasium", "rerun"} & mods


def test_radio_imports_only_numpy_and_scipy():
    mods = _modules_after_import("toa5g.radio")
    heavy = {"mujoco", "gymnasium", "rerun", "gtsam", "filterpy", "yaml"}
    assert not heavy & mods
    assert "toa5g" in mods and "numpy" in mods


@pytest.mark.slow
def test_wheel_contains_only_the_toa5g_namespace(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w",
                           str(tmp_path), str(REPO)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("toa5g-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"toa5g", next(t for t in tops if t.endswith(".dist-info"))}
    for required in ("toa5g/env/_replay.py", "toa5g/estimators/_eskf.py", "toa5g/radio/_range_model.py",
                     "toa5g/assets/quadrotor/scene.xml", "toa5g/assets/quadrotor/quadrotor.xml",
                     "toa5g/assets/quadrotor/README.md", "toa5g/cli.py", "toa5g/sweep.py", "toa5g/paper/results.csv",
                     "toa5g/paper/timing.csv"):
        assert required in names
    assert not any("tests/" in n or "euroc" in n.lower() for n in names)
    assert any(n.startswith("toa5g/estimators/_kernels.") and n.endswith((".so", ".pyd")) for n in names)  # compiled
