"""Every bad input we know of gives one line, ``toa5g: error: ...``, exit 2, naming the file or option and the fix.

Each case here was once a traceback, a hang or a silent wrong answer; the plausibility cases (units, quaternion
order, jumps) are in test_env_plausibility.py, the env's in test_env_gym.py.
"""

from __future__ import annotations

import errno
import gzip
import json
import shutil
from pathlib import Path

import pytest

from toa5g.cli import main
from toa5g.radio import OptionError, OutputPathError, atomic_output


def _error_line(capsys, argv: list[str]) -> str:
    """Run ``toa5g argv``; assert exit 2 and one ``toa5g: error:`` line on stderr; return it."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("toa5g: error: "), err
    return lines[0]


FLAG_CASES = [
    (["--option", "ep_passes=1000000000"], r"--option: eskf.ep_passes: expected an integer >= 0 and <= 1000"),
    (["--option", "accel_noise_density=1e200"], r"accel_noise_density: expected a finite number > 0 and <= 100"),
    (["--option", "gate_chi2=abc"], r"gate_chi2: expected a finite number > 0 .* got 'abc'"),
    (["--option", "quantization_aware=maybe"], r"quantization_aware: expected true or false \(or none\), got 'maybe'"),
    (["--option", "gate_chi=9"], r"unknown eskf option 'gate_chi'.*Did you mean 'gate_chi2'"),
    (["--estimator", "graph", "--option", "ep_passes=2.5"], r"graph.ep_passes: .* \(not a whole number\)"),
    (["--estimator", "multilat", "--option", "zupt=true"], r"multilat takes no options"),
    (["--duration-s", "inf"], r"duration_s"),
    (["--duration-s", "1e12"], r"duration_s"),
    (["--detector", "refined"], r"--detector applies to --radio signal"),
    (["--snr-db", "3"], r"--snr-db applies to --radio signal"),
    (["--link-budget"], r"--link-budget applies to --radio signal"),
    (["--channel", "x.npz"], r"--channel x.npz applies to --radio signal"),
    (["--ground-truth", "gt.txt"], r"--ground-truth applies to a EuRoC folder; builtin:lissajous"),
    (["--imu", "real", "--no-vibration"], r"--no-vibration applies to --imu sim"),
]
"""(replay flags, the message expected): hangs, tracebacks and flags that did nothing, each refused up front."""


@pytest.mark.parametrize(("argv", "message"), FLAG_CASES)
def test_bad_flags_fail_before_the_run_in_one_line(capsys, argv, message):
    import re

    line = _error_line(capsys, ["replay", *argv])
    assert re.search(message, line), line


@pytest.mark.parametrize(("argv", "message"), [
    (["--gain", "max_jump=1"], r"--gain: unknown GeometricGains option 'max_jump'.*Did you mean 'max_jump_rate_mps'"),
    (["--gain", "max_tilt_deg=95"], r"--gain: GeometricGains.max_tilt_deg: expected a finite number > 0 and < 90"),
    (["--gain", "kp"], r"--gain expects KEY=VALUE"),
])
def test_bad_controller_gains_fail_in_one_line(capsys, argv, message):
    import re

    for command in ("hover", "track"):
        line = _error_line(capsys, [command, *argv])
        assert re.search(message, line), line


def test_gains_reach_the_flight_and_its_json(tmp_path):
    out = tmp_path / "hover.json"
    assert main(["hover", "--seconds", "2", "--gain", "max_jump_rate_mps=0.5", "--gain", "kp=5", "--json",
                 str(out)]) == 0
    gains = json.loads(out.read_text())["gains"]
    assert gains["max_jump_rate_mps"] == 0.5 and gains["kp"] == 5.0 and gains["kv"] == 3.0


def test_booleans_are_strict_words():
    from toa5g._options import estimator_options_from

    for word, value in (("no", False), ("off", False), ("0", False), ("false", False), ("YES", True), ("1", True)):
        assert estimator_options_from([f"quantization_aware={word}"], "eskf") == {"quantization_aware": value}
    with pytest.raises(ValueError, match="expected true or false, got 'nope'"):
        estimator_options_from(["joseph=nope"], "eskf")
    with pytest.raises(ValueError, match=r"expected true or false \(or none\), got 'nope'"):
        estimator_options_from(["zupt=nope"], "eskf")  # None is its default (on where the IMU can show rest)
    assert estimator_options_from(["zupt=none"], "eskf") == {"zupt": None}


def test_the_env_checks_its_numbers_at_make(capsys):
    import gymnasium as gym

    import toa5g.env  # noqa: F401  (registers the envs)

    for kwargs, message in (({"control_hz": "fast"}, r"control_hz: expected a finite number > 0"),
                            ({"episode_s": 1e9}, r"episode_s: .* <= 86400 s"),
                            ({"estimator_options": {"ep_passes": -1}}, r"ep_passes: expected an integer >= 0")):
        with pytest.raises(OptionError, match=message):
            gym.make("ToA5GHover-v0", **kwargs)


# -- dataset files -------------------------------------------------------------------------------------------


def _sequence(sequences, tmp_path: Path) -> Path:
    src = sequences["V2_02_medium"][0] / "mav0"
    out = tmp_path / "V2_02_medium"
    for sub in ("imu0", "state_groundtruth_estimate0"):
        shutil.copytree(src / sub, out / "mav0" / sub)
    return out


def _imu_file(folder: Path) -> Path:
    return next((folder / "mav0" / "imu0").glob("data.csv*"))


def _replace_imu(folder: Path, text: str | bytes) -> Path:
    """The sequence's IMU file replaced by ``text`` (plain csv)."""
    _imu_file(folder).unlink()
    path = folder / "mav0" / "imu0" / "data.csv"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def _imu_rows(folder: Path, n: int = 4000) -> list[str]:
    path = _imu_file(folder)
    raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    return raw.decode().splitlines()[: n + 1]


@pytest.mark.parametrize(("corrupt", "message"), [
    (lambda f: _replace_imu(f, "\n" + "\n".join(_imu_rows(f)) + "\n"), None),  # a blank first line is fine
    (lambda f: _imu_file(f).write_bytes(_imu_file(f).read_bytes()[:20000]) if _imu_file(f).suffix == ".gz"
     else _imu_file(f).rename(_imu_file(f).with_suffix(".csv.gz")),
     r"gzip stream is truncated or damaged|not a gzip file"),
    (lambda f: (_imu_file(f).unlink(), (f / "mav0/imu0/data.csv.gz").write_bytes(b"not gzip at all")),
     r"data.csv.gz: EuRoC IMU cannot be read: not a gzip file despite its .gz name"),
    (lambda f: _replace_imu(f, b"#timestamp,a\n\xff\xfe\x00binary\n"), r"data.csv: .*not UTF-8 text"),
    (lambda f: _replace_imu(f, "\n".join([*_imu_rows(f)[:3], "99999999999999999999" + _imu_rows(f)[3][19:]])),
     r"data.csv:4: EuRoC IMU stamp 99999999999999999999 is outside"),
])
def test_damaged_dataset_files_are_one_line_naming_the_file(sequences, tmp_path, capsys, corrupt, message):
    folder = _sequence(sequences, tmp_path)
    corrupt(folder)
    argv = ["replay", "--sequence", str(folder), "--imu", "real", "--duration-s", "10"]
    if message is None:
        assert main(argv) == 0
        return
    import re

    line = _error_line(capsys, argv)
    assert str(folder) in line and re.search(message, line), line


def test_an_unreadable_file_is_one_line_with_the_fix(sequences, tmp_path, capsys, monkeypatch):
    from toa5g.env import _datasets

    folder = _sequence(sequences, tmp_path)

    def denied(path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(_datasets, "_open_text", denied)  # (as root, chmod 000 does not stop a read)
    line = _error_line(capsys, ["replay", "--sequence", str(folder), "--imu", "real"])
    assert "permission denied; check the file's read permissions" in line


@pytest.mark.parametrize(("content", "message"), [
    (b"", r"empty.npz: not a readable .npz channel file"),
    (b"PK\x03\x04 truncated", r"empty.npz: not a readable .npz channel file"),
])
def test_damaged_channel_files_are_one_line(tmp_path, capsys, content, message):
    import re

    path = tmp_path / "empty.npz"
    path.write_bytes(content)
    line = _error_line(capsys, ["replay", "--radio", "signal", "--channel", str(path), "--duration-s", "2"])
    assert re.search(message, line), line


# -- config files ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "text", "message"), [
    ("c.yaml", "sequences: [a\nbs: [2", r"c.yaml: not valid YAML: line 2, column 3"),
    ("c.toml", "sequences = [\n", r"c.toml: not valid TOML"),
    ("c.json", '{"sequences": ', r"c.json: not valid JSON"),
    ("c.yaml", b"\xff\xfesequences: x", r"c.yaml: not UTF-8 text"),
    ("c.yaml", "bs: [2, x]", r"c.yaml: bs: expected an integer >= 2 and <= 64, got 'x'"),
    ("c.yaml", "workers: 0", r"workers: expected an integer >= 1"),
    ("c.yaml", "paper: maybe", r"paper: expected true or false"),
    ("c.yaml", "backend: rai", r"unknown .*backend 'rai'.*Did you mean 'ray'"),
    ("c.yaml", "sequence: [a]", r"unknown key in c.yaml: 'sequence'.*Did you mean 'sequences'"),
    ("c.yaml", "options: {eskf: {ep_passes: 1000000000}}", r"ep_passes: expected an integer >= 0 and <= 1000"),
])
def test_sweep_config_errors_name_the_file_and_key(tmp_path, capsys, name, text, message):
    import re

    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    argv = ["sweep", "--config", str(path), "--out", str(tmp_path / "out"), "--dry-run"]
    if "sequences" not in str(text) or "sequence:" in str(text):
        argv += ["--sequences", "builtin:hover", "--imu", "sim"]
    line = _error_line(capsys, argv)
    assert re.search(message, line), line


def test_sweep_flags_that_do_nothing_are_errors(tmp_path, capsys):
    base = ["sweep", "--sequences", "builtin:hover", "--imu", "sim", "--out", str(tmp_path / "o"), "--dry-run"]
    assert "--detectors applies to the signal radio" in _error_line(capsys, [*base, "--detectors", "refined"])
    assert "--channel quadriga applies to the signal radio" in _error_line(capsys, [*base, "--channel", "quadriga"])
    assert "it needs --backend ray" in _error_line(capsys, [*base, "--address", "auto"])


# -- results folders ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "out"
    assert main(["sweep", "--sequences", "builtin:hover", "--imu", "sim", "--scenarios", "mmmagic", "--bs", "4",
                 "--estimators", "eskf", "--duration-s", "3", "--backend", "serial", "--out", str(out),
                 "--no-progress", "--no-report"]) == 0
    return out


def test_a_damaged_run_file_in_report_is_one_line(tiny_sweep, tmp_path, capsys):
    folder = tmp_path / "out"
    shutil.copytree(tiny_sweep, folder)
    capsys.readouterr()
    run = next((folder / "runs").glob("*.npz"))
    run.write_bytes(run.read_bytes()[:100])
    line = _error_line(capsys, ["report", str(folder)])
    assert f"{run}: a damaged run file" in line and "rerun the sweep" in line


def test_report_writes_figures_only_inside_its_folder_whatever_the_records_say(tiny_sweep, tmp_path, capsys):
    folder = tmp_path / "deep" / "out"
    shutil.copytree(tiny_sweep, folder)
    records = folder / "records.jsonl"
    tampered = [json.loads(line) for line in records.read_text().splitlines()]
    for r in tampered:
        r["scenario"] = "../../escaped"
        r["sequence"] = "/tmp/../../escaped"
    records.write_text("".join(json.dumps(r) + "\n" for r in tampered))
    assert main(["report", str(folder)]) == 0
    assert not list((tmp_path).glob("*escaped*")) and not list((tmp_path / "deep").glob("*escaped*"))
    pngs = list(folder.glob("*.png"))
    assert pngs and all(p.parent == folder for p in pngs)
    bad_id = [dict(tampered[0], run_id="../../../x")]
    records.write_text("".join(json.dumps(r) + "\n" for r in bad_id))
    assert "is not a toa5g run id" in _error_line(capsys, ["report", str(folder)])


def test_a_full_disk_leaves_no_partial_file_and_says_so(tmp_path):
    target = tmp_path / "result.json"
    with pytest.raises(OutputPathError, match=r"result.json: the disk is full; nothing was written"):
        with atomic_output(target) as partial:
            Path(partial).write_text("{")
            raise OSError(errno.ENOSPC, "No space left on device", str(partial))
    assert list(tmp_path.iterdir()) == []
    from toa5g.cli import _one_line  # an OS error anywhere else: its file, its reason and the fix

    assert _one_line(OSError(errno.ENOSPC, "No space left on device", "/x/rec.jsonl")) == (
        "/x/rec.jsonl: No space left on device (the disk is full: free space or write elsewhere)")


def test_a_real_bug_keeps_its_traceback_and_debug_shows_every_error(monkeypatch, capsys):
    import toa5g.cli as cli

    def bug(args):
        raise AttributeError("a bug")

    with pytest.raises(OptionError):
        cli.main(["--debug", "replay", "--option", "ep_passes=-1"])
    monkeypatch.setattr(cli, "_run_replay", bug)
    with pytest.raises(AttributeError):
        cli.main(["replay"])
