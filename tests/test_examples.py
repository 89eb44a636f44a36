"""Examples run as tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_compare_estimators_example(capsys):
    rows = _load("compare_estimators").main(["--duration-s", "15"])
    by_name = {r["estimator"]: r for r in rows}
    assert by_name["truth"]["ate_m"] < 1e-9
    assert by_name["eskf"]["ate_m"] < 0.5 < by_name["imu"]["ate_m"]  # ranges beat dead reckoning
    assert "eskf" in capsys.readouterr().out
