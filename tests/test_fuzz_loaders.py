"""Property-based fuzzing of every file loader: a damaged file gives a valid result or OUR error naming the file.

Each loader gets files made by mutating a valid one (bytes cut, inserted or replaced, numbers swapped for
nan/inf/huge/negative/text, lines dropped or duplicated, truncation) and raw bytes. The property: the loader
returns, or raises its own exception type with the file's name in the message; never another exception, never
a hang (each example has a deadline). ``FUZZ_EXAMPLES`` sets the examples per loader (CI: the default).
"""

from __future__ import annotations

import io
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from toa5g.env import DatasetError
from toa5g.env._datasets import load_asl_ground_truth, load_asl_imu, load_sensor_yaml, load_tum
from toa5g.radio import ChannelFileError, Deployment, DeploymentError, load_quadriga

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=EXAMPLES, deadline=3000, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_T0 = 1403715273262142976
ASL_GT = "#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,b_w_x,b_w_y,b_w_z,b_a_x,b_a_y,b_a_z\n" + "".join(
    f"{_T0 + k * 5_000_000},{0.01 * k:.4f},1.0,1.2,1.0,0.0,0.0,0.0,2.0,0,0,0,0,0,0,0,0\n" for k in range(40))
ASL_IMU = "#timestamp,w_x,w_y,w_z,a_x,a_y,a_z\n" + "".join(
    f"{_T0 + k * 5_000_000},0.01,-0.02,0.003,9.79,0.1,-0.2\n" for k in range(40))
TUM = "# t x y z qx qy qz qw\n" + "".join(f"{1403715273.26 + 0.005 * k:.3f} {0.01 * k:.3f} 1.0 1.2 0 0 0 1\n"
                                           for k in range(40))
SENSOR_YAML = """sensor_type: imu
comment: VI-Sensor IMU (ADIS16448)
rate_hz: 200
gyroscope_noise_density: 1.6968e-04
gyroscope_random_walk: 1.9393e-05
accelerometer_noise_density: 2.0000e-3
accelerometer_random_walk: 3.0000e-3
"""
DEPLOYMENT = """name = "lab"
scenario = "3gpp"
[room]
min = [-4.0, -4.0, 0.0]
max = [4.0, 4.0, 3.5]
[[bs]]
id = "north"
position = [0.0, 4.5, 3.0]
[[bs]]
id = "east"
position = [4.5, 0.0, 2.5]
[[bs]]
id = "south"
position = [0.0, -4.5, 2.0]
[[obstacle]]
kind = "box"
center = [0.0, 3.0, 1.5]
half_size = [2.0, 0.1, 1.5]
penetration_loss_db = 20.0
[[obstacle]]
kind = "cylinder"
center = [2.0, -2.0, 1.5]
radius = 0.3
half_height = 1.5
"""
SWEEP_YAML = """sequences: [builtin:hover]
imu: [sim]
scenarios: [mmmagic]
bs: [4, 5]
estimators: [eskf]
seeds: [0, 1]
duration_s: 3
workers: 2
options:
  eskf: {zupt: true, gate_chi2: 25}
"""

_WEIRD = ["nan", "inf", "-inf", "-1", "0", "1e400", "1e308", "-0.0", "", "abc", "1e19", "99999999999999999999",
          "true", "[", "{", '"', "0x10", "1_000", "１"]


def _mutate(base: bytes, edits: list[tuple[int, int, int, bytes]]) -> bytes:
    """Apply (kind, position, length, payload) edits: 0 replace bytes, 1 insert, 2 delete, 3 swap a number token
    for a weird one, 4 duplicate a line, 5 drop a line, 6 truncate."""
    data = bytearray(base)
    for kind, pos, length, payload in edits:
        pos = pos % (len(data) + 1)
        if kind == 0:
            data[pos:pos + len(payload)] = payload
        elif kind == 1:
            data[pos:pos] = payload
        elif kind == 2:
            del data[pos:pos + length]
        elif kind == 3:
            tokens = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", bytes(data)))
            if tokens:
                m = tokens[pos % len(tokens)]
                data[m.start():m.end()] = _WEIRD[length % len(_WEIRD)].encode()
        elif kind in (4, 5):
            lines = bytes(data).split(b"\n")
            k = pos % len(lines)
            lines[k:k + 1] = [lines[k], lines[k]] if kind == 4 else []
            data = bytearray(b"\n".join(lines))
        else:
            del data[pos:]
    return bytes(data)


def files(base: str | bytes) -> st.SearchStrategy[bytes]:
    """Damaged versions of ``base``: mostly mutations, some raw bytes."""
    edit = st.tuples(st.integers(0, 6), st.integers(0, 10_000), st.integers(0, 40), st.binary(min_size=1, max_size=6))
    base = base.encode() if isinstance(base, str) else base
    return st.one_of(st.builds(_mutate, st.just(base), st.lists(edit, min_size=1, max_size=6)),
                     st.binary(max_size=200))


def _check(load: Callable[[Path], object], name: str, content: bytes, ours: type[Exception]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_bytes(content)
        try:
            load(path)
            event("loaded")
        except ours as exc:
            event(f"refused: {type(exc).__name__}")
            assert name in str(exc), f"{type(exc).__name__} without the file's name: {exc}"


def _load_config(path: Path):
    from toa5g._sweep_cli import load_config

    return load_config(path)


LOADERS = {  # loader: (its valid file, the name it is written under, the loader, our exception for it)
    "asl_ground_truth": (ASL_GT, "data.csv", load_asl_ground_truth, DatasetError),
    "asl_imu": (ASL_IMU, "data.csv", lambda p: load_asl_imu(p, _T0), DatasetError),
    "tum": (TUM, "traj.txt", load_tum, DatasetError),
    "sensor_yaml": (SENSOR_YAML, "sensor.yaml", load_sensor_yaml, DatasetError),
    "deployment_toml": (DEPLOYMENT, "site.toml", Deployment.load, DeploymentError),
    "sweep_config": (SWEEP_YAML, "sweep.yaml", _load_config, ValueError),  # the CLI prints these as one line
}


@pytest.mark.parametrize("loader", sorted(LOADERS))
@FUZZ
@given(data=st.data())
def test_text_loaders(loader, data):
    base, name, load, ours = LOADERS[loader]
    _check(load, name, data.draw(files(base), label="content"), ours)


def _channel_arrays(n_bs: int, n: int, paths: int) -> dict[str, np.ndarray]:
    t = np.arange(n) * 0.2
    rx = np.column_stack([np.linspace(0, 1, n), np.zeros(n), np.ones(n)])
    bs = np.array([[4.0, 0, 3], [-4, 0, 3], [0, 4, 3], [0, -4, 3]])[:n_bs]
    d0 = np.linalg.norm(rx[None] - bs[:, None], axis=2) / 3e8
    delays = d0[:, :, None] + np.arange(paths) * 1e-8
    return {"t_s": t, "p_rx_W": rx, "p_bs_W": bs, "delays_s": delays,
            "gains": np.full(delays.shape, 0.1 + 0.1j), "n_paths": np.full((n_bs, n), paths), "fc_hz": np.array(3.5e9)}


_CHANNEL = io.BytesIO()
np.savez(_CHANNEL, **_channel_arrays(4, 6, 3))

_VALUES = st.sampled_from([np.nan, np.inf, -1.0, 0.0, 1e300, -1e-9])


@st.composite
def channel_dicts(draw) -> dict[str, np.ndarray]:
    """A channel file's arrays with some removed, reshaped, retyped or poisoned."""
    arrays = _channel_arrays(draw(st.integers(1, 4)), draw(st.integers(1, 6)), draw(st.integers(1, 3)))
    for key in draw(st.lists(st.sampled_from(sorted(arrays)), max_size=3)):
        action = draw(st.integers(0, 4))
        if key not in arrays:
            continue
        if action == 0:
            del arrays[key]
        elif action == 1:
            arrays[key] = arrays[key].reshape(-1)[: draw(st.integers(0, 5))]
        elif action == 2:
            arrays[key] = np.array(["text"] * max(1, arrays[key].size))
        elif arrays[key].size and arrays[key].dtype.kind in "iufc":
            flat = arrays[key].astype(complex if key == "gains" else float).reshape(-1)
            flat[draw(st.integers(0, flat.size - 1))] = draw(_VALUES)
            arrays[key] = flat.reshape(arrays[key].shape)
    return arrays


@FUZZ
@given(st.one_of(files(_CHANNEL.getvalue()), channel_dicts()))
def test_channel_npz(content):
    if isinstance(content, dict):
        buffer = io.BytesIO()
        np.savez(buffer, **content)
        content = buffer.getvalue()
    _check(load_quadriga, "channels.npz", content, ChannelFileError)


def test_the_mutations_reach_the_checks():
    """The fuzzer's edits make the errors they should (so the properties above are not vacuous)."""
    cases = [(_mutate(ASL_GT.encode(), [(3, 4, 0, b"x")]), "NaN or inf"),
             (_mutate(ASL_GT.encode(), [(6, 40, 0, b"x")]), "data rows"),
             (_mutate(ASL_GT.encode(), [(4, 3, 0, b"x")]), "must increase strictly")]
    for content, message in cases:
        with pytest.raises(DatasetError, match=message):
            _check(load_asl_ground_truth, "data.csv", content, ())
