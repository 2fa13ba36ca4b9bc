"""Issue #20 items 13-16, each as the audit found it: a traceback, a hang, a zip bomb, a
refusal that still wrote. Each must now be one line naming the option or file, a non-zero exit,
nothing written, and quick (docs/reliability.md gives the measured times).
``test_hostile_options.py`` then drives every option of every command the same way."""

from __future__ import annotations

import io
import json
import os
import resource
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from xrm_teleop.cli import main
from xrm_teleop.config import read_toml
from xrm_teleop.errors import ConfigError, DataError
from xrm_teleop.predict.learner import Learner, LearnerConfig, read_weights

REPO = Path(__file__).resolve().parents[1]


def _run(capsys, argv: list[str]) -> tuple[int, str, float]:
    """(exit code, stderr, seconds) of the command line, argparse's refusals included."""
    t0 = time.monotonic()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    seconds = time.monotonic() - t0
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert code not in (0, None), err
    return code, err, seconds


def _last_line(err: str) -> str:
    return [line for line in err.splitlines() if line.strip()][-1]


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _session(tmp_path: Path, *extra: str) -> list[str]:
    return ["session", "--subject", "S01", "--input", "sim:sim-01", "--non-interactive",
            "--no-rerun", "--task-seconds", "0.5", "--subjects-dir", str(tmp_path / "subjects"),
            *extra]  # fmt: skip


# ---- item 13: tracebacks --------------------------------------------------------------------
STUDY_TRACEBACKS = {
    ("--n", "1e20"): "--n: '1e20' is not a whole number",
    ("--n", "100000000000000000000"): "--n: 100000000000000000000 is too large",
    ("--workers", "100000000000000000000"): "--workers: 100000000000000000000 is too large",
    ("--grid", "alpha="): "--grid 'alpha=': an empty value",
    ("--grid", "alpha=0.1;gamma=0.9"): "--grid 'alpha=0.1;gamma=0.9': '0.1;gamma=0.9' is not a",
    ("--grid", "scale=sum,pi"): "--grid scale=pi: learner.prediction_scale",
    ("--grid", "alpha=0.1"): "--no-analysis: a grid's table is its analysis",
}


@pytest.mark.parametrize("args", STUDY_TRACEBACKS, ids=" ".join)
def test_study_arguments_that_were_tracebacks_are_one_line(tmp_path, capsys, args):
    out = tmp_path / "out"
    argv = ["study", *args, "--task-seconds", "0.5", "--out", str(out), "--no-analysis"]
    _, err, _ = _run(capsys, argv)
    assert STUDY_TRACEBACKS[args] in _last_line(err)
    assert not out.exists()  # before: --workers 1e20 failed after making --out


def test_sweep_snapshot_where_it_cannot_be_written_is_refused_before_the_sweep(capsys, tmp_path):
    for where, message in (
        ("/proc/x.png", "--snapshot: /proc/x.png: cannot be written"),  # was FileNotFoundError
        (str(tmp_path), "a folder is already there"),  # said "snapshot: DIR", wrote nothing
        (str(tmp_path / "s.txt"), "use a .png file name"),
    ):
        code, err, seconds = _run(capsys, ["sweep", "--seconds", "0.5", "--snapshot", where])
        assert code == 2 and message in _last_line(err)
    assert _files(tmp_path) == []


@pytest.mark.parametrize("command", ["bus-emulator", "di149-emulator", "sleeve-emulator"])
@pytest.mark.parametrize("address", ["256.1.1.1:80", "[::1:0", "host name:80", "1.2.3.4:99999"])
def test_an_emulator_tcp_address_that_cannot_be_one_is_refused(capsys, command, address):
    code, err, _ = _run(capsys, [command, "--tcp", address])  # 256.1.1.1: OSError traceback
    assert code == 2 and "argument --tcp" in _last_line(err)


def test_an_emulator_serves_on_an_ipv6_address(tmp_path):
    """``--tcp [::1]:0`` was a traceback: now the bracketed address is served (port 0: a free
    one), and the URL it prints is the one a host opens."""
    import socket

    try:
        socket.create_server(("::1", 0), family=socket.AF_INET6).close()
    except OSError:
        pytest.skip("no IPv6 loopback here")
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "sleeve-emulator", "--tcp", "[::1]:0", "--no-live"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert "use --tactors sleeve:socket://[::1]:" in line, proc.stderr.read()
        port = int(line.split("socket://[::1]:")[1].split()[0])
        with socket.create_connection(("::1", port), timeout=5):
            pass
    finally:
        proc.terminate()
        proc.wait(10)


def test_analyze_window_inf_is_refused_before_anything_is_written(tmp_path, capsys):
    session = _recorded_session(tmp_path)
    before = _files(session)
    code, err, _ = _run(capsys, ["analyze", str(session), "--lead-window-s", "inf"])
    assert code == 2 and "--lead-window-s: inf: must be a positive, finite" in _last_line(err)
    assert _files(session) == before  # before: the report was written, then a traceback


def test_a_protocol_nested_5000_deep_is_a_message(tmp_path, capsys):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")  # RecursionError in tomllib
    with pytest.raises(ConfigError, match="nested too deeply"):
        read_toml(deep)
    code, err, _ = _run(capsys, ["study", "--protocol", str(deep), "--out", str(tmp_path / "o")])
    assert code == 1 and f"{deep}: nested too deeply" in _last_line(err)
    assert not (tmp_path / "o").exists()


# ---- item 14: hangs -------------------------------------------------------------------------
def _returns_within(seconds: float, call) -> object:
    """``call()``'s result or exception, failing the test if it takes longer (a hang)."""
    box: dict = {}

    def target() -> None:
        try:
            box["value"] = call()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), f"still blocked after {seconds} s"
    if "error" in box:
        raise box["error"]
    return box.get("value")


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "pipe.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("option", ["--protocol", "--rig", "--weights"])
@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "folder"])
def test_a_special_file_as_a_session_file_is_refused_at_once(
    tmp_path, capsys, fifo, option, special
):
    path = {"fifo": str(fifo), "folder": str(tmp_path)}.get(special, special)
    if option == "--weights" and special == "fifo":
        path = str(fifo.rename(tmp_path / "pipe.npz"))
    code, err, seconds = _run(capsys, _session(tmp_path, option, path))
    assert code == 2 and f"argument {option}:" in _last_line(err)
    assert "not a" in _last_line(err) and path in _last_line(err)
    assert not (tmp_path / "subjects").exists()


@pytest.mark.parametrize("spec", ["recorded:{fifo}", "recorded:/dev/zero", "sim:{fifo}"])
def test_a_special_file_in_an_input_spec_is_refused_at_once(tmp_path, capsys, fifo, spec):
    spec = spec.format(fifo=fifo)
    argv = _session(tmp_path)
    argv[argv.index("sim:sim-01")] = spec
    code, err, seconds = _returns_within(20, lambda: _run(capsys, argv))
    assert "not a trial table file" in _last_line(err) or "not a TOML file" in _last_line(err)
    assert not (tmp_path / "subjects").exists()


def test_the_library_reads_no_special_file_and_caps_sizes(tmp_path, fifo):
    from xrm_teleop.devices.rig import load_rig
    from xrm_teleop.experiment.protocol import load_protocol
    from xrm_teleop.trial_file import read_trial_table

    with pytest.raises(ConfigError, match="is a FIFO"):
        _returns_within(5, lambda: load_rig(fifo))  # before: blocked in open() for ever
    with pytest.raises(ConfigError, match="is a character device"):
        _returns_within(5, lambda: load_protocol("/dev/zero"))  # before: read until OOM
    with pytest.raises(DataError, match="is a FIFO"):
        _returns_within(5, lambda: read_weights(fifo))
    with pytest.raises(DataError, match="is a FIFO"):
        _returns_within(5, lambda: read_trial_table(fifo))
    huge = tmp_path / "huge.toml"
    with open(huge, "wb") as fh:
        fh.truncate(2 << 20)  # sparse: 2 MiB of zeros, nothing on disk
    with pytest.raises(ConfigError, match=r"is 2\.0 MiB, more than any TOML file \(1\.0 MiB\)"):
        load_protocol(huge)


# ---- item 15: the weights "zip bomb" --------------------------------------------------------
def _npy_header(shape: tuple, dtype: str) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": dtype, "fortran_order": False, "shape": shape}
    )
    return buf.getvalue()  # the magic string and the header


def _bomb(path: Path, n_values: int) -> Path:
    """A weights.npz whose weights.npy says (1, n_values) float64 of zeros, deflated: a few
    hundred kB on disk, n_values * 8 bytes once loaded."""
    meta = Learner(LearnerConfig()).npz_bytes()
    with zipfile.ZipFile(io.BytesIO(meta)) as good:
        metadata = good.read("metadata.npy")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("metadata.npy", metadata)
        with zf.open("weights.npy", "w", force_zip64=True) as member:
            member.write(_npy_header((1, n_values), "<f8"))
            zero = bytes(1 << 20)
            for _ in range(n_values * 8 >> 20):
                member.write(zero)
    return path


def test_a_weights_zip_bomb_is_refused_from_its_header_without_the_memory(tmp_path):
    bomb = _bomb(tmp_path / "weights.npz", 25_000_000)  # 200 MB of float64 when loaded
    assert bomb.stat().st_size < 500_000
    probe = (
        "import resource, sys\n"
        "from xrm_teleop.predict.learner import read_weights\n"
        "from xrm_teleop.errors import DataError\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n"
        "    read_weights(sys.argv[1])\n"
        "except DataError as exc:\n"
        "    print(exc)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(bomb)], cwd=REPO, capture_output=True, text=True,
        timeout=60,
    )  # fmt: skip
    message, grown_kb = out.stdout.strip().splitlines()
    assert str(bomb) in message and "shape (1, 25000000)" in message  # names the file
    assert int(grown_kb) < 50_000, f"grew {grown_kb} kB reading a refused file"
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss > 0


def _rewrite(path: Path, weights, meta: dict) -> Path:
    with path.open("wb") as fh:
        np.savez(fh, weights=weights, metadata=np.array(json.dumps(meta)))
    return path


def test_weights_of_the_wrong_kind_are_refused_naming_the_file(tmp_path):
    good = Learner(LearnerConfig()).save(tmp_path / "good.npz")
    weights, meta = read_weights(good)
    cases = {
        "complex": (weights.astype(np.complex128), meta, "complex128 numbers, not real floats"),
        "objects": (np.array([[None]], dtype=object), meta, "object numbers, not real floats"),
        "3-d": (weights[None], meta, "weights array of shape (1, 1, 97)"),
        "joint-knee": (weights, {**meta, "layout": {**meta["layout"], "joints": ["knee"]},
                                 "joint": "knee"}, "joints ['knee']"),  # fmt: skip
        "joint-twice": (np.vstack([weights, weights]),
                        {**meta, "layout": {**meta["layout"], "joints": ["shoulder"] * 2}},
                        "each once"),  # fmt: skip
        "layout-lies": (weights[:, :10], {**meta, "layout": {**meta["layout"], "n_features": 10}},
                        "is not the one its settings give"),  # fmt: skip
    }
    for name, (w, m, message) in cases.items():
        path = _rewrite(tmp_path / f"{name}.npz", w, m) if name != "objects" else None
        if path is None:
            path = tmp_path / "objects.npz"
            with path.open("wb") as fh:
                np.savez(fh, weights=w, metadata=np.array(json.dumps(m)), allow_pickle=True)
        with pytest.raises(DataError) as refused:
            Learner.load(path)
        assert str(path) in str(refused.value) and message in str(refused.value), name
    extra = tmp_path / "extra.npz"
    with extra.open("wb") as fh:
        np.savez(fh, weights=weights, metadata=np.array(json.dumps(meta)), more=np.zeros(3))
    with pytest.raises(DataError, match="it holds metadata.npy, more.npy, weights.npy"):
        read_weights(extra)


# ---- item 16: refusals that still wrote -----------------------------------------------------
REFUSED_SESSIONS = [
    ("--tasks", "predictive"),  # needs weights
    ("--tactors", "bogus"),
    ("--input", "gamepad:nope"),
    ("--protocol", "{bad_protocol}"),
    ("--rig", "{bad_rig}"),
    ("--order-index", "3"),  # the paper's protocol has no counterbalancing: it did nothing
    ("--arm", "dxl:/dev/does-not-exist"),
]


@pytest.mark.parametrize("args", REFUSED_SESSIONS, ids=" ".join)
def test_a_refused_session_leaves_no_folder(tmp_path, capsys, args):
    bad_protocol = tmp_path / "p.toml"
    bad_protocol.write_text("[learner]\ngamma = 2\n")
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("[di149]\nstale_s = 1e9\n")
    argv = _session(tmp_path, args[0], args[1].format(bad_protocol=bad_protocol, bad_rig=bad_rig))
    _run(capsys, argv)
    assert not (tmp_path / "subjects").exists()  # before: an empty subjects/ was left


def test_study_with_a_bad_profile_makes_no_output_folder(tmp_path, capsys):
    bad = tmp_path / "bad" / "profile.toml"
    bad.parent.mkdir()
    bad.write_text("simulated = true\n[operator]\nrt_mu_s = 99\n")
    out = tmp_path / "out"
    code, err, _ = _run(capsys, ["study", "--subjects", str(bad), "--out", str(out)])
    assert code == 1 and f"{bad}: operator.rt_mu_s" in _last_line(err)
    assert not out.exists()  # before: out/subjects was made, then each worker failed


def test_study_live_names_a_subject_of_the_study_before_out_exists(tmp_path, capsys):
    out = tmp_path / "out"
    code, err, _ = _run(capsys, ["study", "--n", "2", "--live", "S99", "--out", str(out)])
    assert "--live S99: not one of this study's subjects (sim-01, sim-02)" in _last_line(err)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--subject", "../../x"], "argument --subject: '../../x' is not allowed"),
        (["--rig-name", "../x"], "argument --rig-name: '../x' is not allowed"),
        (["--rig-name", "bench", "--subjects-dir", "{tmp}"], "--subjects-dir is where"),
        (["--subject", "S01", "--calibration-dir", "{tmp}"], "--calibration-dir holds rig"),
        (["--range-seconds", "5"], "--range-seconds is an option of the arm's"),
        (["--arm", "dxl:/dev/null", "--seconds", "5"], "--seconds is an option of the stick's"),
    ],
)
def test_calibrate_names_are_checked_and_unused_options_refused(tmp_path, capsys, args, message):
    argv = ["calibrate", "--input", "di149:/dev/does-not-exist",
            *(a.format(tmp=tmp_path) for a in args)]  # fmt: skip
    if "--arm" in args:
        argv[1:3] = []
    code, err, _ = _run(capsys, argv)
    assert message in _last_line(err)
    assert _files(tmp_path) == []


def test_calibration_paths_refuse_unsafe_names_and_writes_are_atomic(tmp_path):
    from xrm_teleop.devices.inputs.di149_calibration import (
        Di149Calibration,
        calibration_path,
        load_calibration,
        save_calibration,
    )

    for subject, rig in (("../../x", None), (None, "../x"), ("S01\n", None)):
        with pytest.raises(ConfigError, match="is not allowed"):
            calibration_path(subject, rig, tmp_path)
    path = calibration_path("S01", None, tmp_path)
    save_calibration(Di149Calibration(rest_noise=0.01), path)
    os.utime(path, (0, 0))  # the first one, made at 1970-01-01
    save_calibration(Di149Calibration(rest_noise=0.02), path)
    assert load_calibration(path).rest_noise == 0.02
    kept = path.with_name("calibration-di149.19700101T000000Z.toml")
    assert load_calibration(kept).rest_noise == 0.01  # the earlier one is kept, not lost
    assert not list(path.parent.glob("*.tmp"))


def test_two_runs_can_never_share_one_out_folder(tmp_path, capsys):
    from xrm_teleop.experiment.study import fresh_out_dir

    out = tmp_path / "out"
    barrier = threading.Barrier(8)
    results: list = []

    def claim() -> None:
        barrier.wait()
        try:
            results.append(fresh_out_dir(out))
        except ConfigError as exc:
            results.append(exc)

    threads = [threading.Thread(target=claim) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(isinstance(r, Path) for r in results) == 1  # before: all 8 ran, and merged
    code, err, _ = _run(capsys, ["study", "--n", "1", "--out", str(out)])
    assert "another run has taken it" in _last_line(err)


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "1e300"])
def test_replay_threshold_must_be_a_finite_threshold(tmp_path, capsys, value):
    trial = _recorded_session(tmp_path) / "01-training.parquet"
    code, err, _ = _run(capsys, ["replay", str(trial), "--no-plot", f"--threshold={value}"])
    assert code == 2 and "argument --threshold:" in _last_line(err)


def test_replay_options_it_would_not_use_are_refused(tmp_path, capsys):
    session = _recorded_session(tmp_path)
    trial = session / "01-training.parquet"
    weights = Learner(LearnerConfig()).save(tmp_path / "weights.npz")
    before = _files(session)
    code, err, _ = _run(capsys, ["replay", str(trial), "--train", str(trial), "--no-plot"])
    assert "--train is the trial the variants re-learn from" in _last_line(err)
    code, err, _ = _run(capsys, ["replay", str(trial), "--weights", str(weights), "--no-plot"])
    assert "learned online (it has learning rows)" in _last_line(err)  # before: ignored
    assert _files(session) == before


UNUSED_OPTIONS = [
    (["devices", "--no-probe", "--timeout", "2"], "--timeout is the probe's reply timeout"),
    (["di149-emulator", "--pattern", "rest", "--period", "3"], "--period is the circle's"),
    (["view", "{session}", "--web-port", "9000"], "--web-port is the web viewer's"),
    (["analyze", "{session}", "--subject", "S01", "--no-figures"], "--subject picks the"),
    (["sweep", "--rig", "{rig}"], "--rig is read for its [arm] table"),
    (["sweep", "--arm", "dxl:/dev/null", "--seed", "3"], "--seed seeds the simulated arm"),
    (["study", "--workers", "2", "--dask", "tcp://127.0.0.1:1"], "--workers is the number"),
    (["power", "--workers", "2", "--dask", "tcp://127.0.0.1:1"], "--workers is the number"),
]


@pytest.mark.parametrize(("argv", "message"), UNUSED_OPTIONS, ids=lambda v: " ".join(v)[:30])
def test_an_option_the_command_would_not_use_is_refused(tmp_path, capsys, argv, message):
    session = _recorded_session(tmp_path)
    rig = tmp_path / "rig.toml"
    rig.write_text("[arm]\n")
    argv = [a.format(session=session, rig=rig) for a in argv]
    if argv[0] in ("study", "power"):
        argv += ["--out", str(tmp_path / "out")]
    before = _files(tmp_path)
    code, err, seconds = _returns_within(20, lambda: _run(capsys, argv))
    assert message in _last_line(err)
    assert _files(tmp_path) == before


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        (["--silent", "9@1"], "--silent '9@1': ID or ID@SECONDS, e.g. 3@10, where ID is a servo"),
        (["--silent", "3@nan"], "--silent '3@nan': ID or ID@SECONDS"),
        (["--silent", "3@"], "--silent '3@': ID or ID@SECONDS"),
        (["--slow", "7:5"], "--slow '7:5': ID:MILLISECONDS"),
        (["--slow", "2:inf"], "--slow '2:inf': ID:MILLISECONDS"),
        (["--ids", "1,2,3,3"], "--ids 1,2,3,3: each joint's servo needs its own ID"),
        (["--overload-after", "nan"], "argument --overload-after: nan"),
    ],
)
def test_bus_emulator_faults_name_real_servos_and_finite_times(flag, message):
    """Each of these was accepted: a fault that could never happen, and the bus served on."""
    proc = subprocess.run(
        [sys.executable, "-m", "xrm_teleop", "bus-emulator", "--quiet", *flag],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert message in _last_line(proc.stderr)


# ---- fixtures -------------------------------------------------------------------------------
def _recorded_session(tmp_path: Path) -> Path:
    """A session folder holding one short training trial (real tables, learning rows)."""
    from xrm_teleop.experiment.recording import TrialRecorder
    from xrm_teleop.sim.loop import make_rig, run_trial
    from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

    folder = tmp_path / "S01" / "sessions" / "20240101T000000Z"
    if not (folder / "01-training.parquet").exists():
        folder.mkdir(parents=True)
        rig = make_rig(ScriptedInput(sweep_script(2.0)), learner=Learner(LearnerConfig()))
        rig.learner.start_task(training=True)
        rig.recorder = TrialRecorder(folder / "01-training", {"task": "training"}, rerun=False)
        run_trial(rig, 40)
    return folder
