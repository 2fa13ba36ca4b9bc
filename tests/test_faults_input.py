"""Issue #13, bad input tried on purpose: every value finite and in range, checked before
anything is written; a message, never a traceback (docs/reliability.md lists each attack)."""

from __future__ import annotations

import contextlib
import socket
import threading

import pytest

from xrm_teleop.cli import main
from xrm_teleop.config import from_mapping
from xrm_teleop.errors import ConfigError
from xrm_teleop.experiment.folders import check_subject_id
from xrm_teleop.experiment.protocol import load_protocol
from xrm_teleop.experiment.study import check_dask_address, fresh_out_dir, parse_grid


def _session(tmp_path, *extra: str) -> list[str]:
    return [
        "session",
        "--subject",
        "S01",
        "--input",
        "sim:sim-01",
        "--subjects-dir",
        str(tmp_path / "subjects"),
        "--non-interactive",
        "--task-seconds",
        "1",
        "--no-rerun",
        *extra,
    ]


def _one_line_error(capsys, code: int) -> str:
    err = capsys.readouterr().err
    assert code != 0, err
    assert "Traceback" not in err
    return err


def _refusal(capsys, argv: list[str], exit_code: int | None = None) -> str:
    """Run the command line; its error (argparse's usage refusal, exit 2, counts too)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = _one_line_error(capsys, code)
    if exit_code is not None:
        assert code == exit_code, err
    return err


RIG_ATTACKS = {
    "[di149]\nstale_s = inf\n": "di149.stale_s: inf is not allowed",
    "[sleeve]\nhello_timeout_s = inf\n": "sleeve.hello_timeout_s: inf is not allowed",
    "[gamepad]\ndeadzone = nan\n": "gamepad.deadzone: nan is not allowed",
    "di149 = 3\n": "di149: expected a table [di149], got 3",
}


@pytest.mark.parametrize("text", RIG_ATTACKS)
def test_rig_file_attacks_are_refused_before_anything_is_written(tmp_path, capsys, text):
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    err = _one_line_error(capsys, main(_session(tmp_path, "--rig", str(rig))))
    assert RIG_ATTACKS[text] in err
    assert not (tmp_path / "subjects").exists()


PROTOCOL_ATTACKS = {
    "[servo]\nload_noise_sd = inf\n": "servo.load_noise_sd: inf is not allowed",
    "[arm]\ngravity = nan\n": "arm.gravity: nan is not allowed",
    "[switch_cue]\nduration_s = inf\n": "switch_cue.duration_s: inf is not allowed",
    "[tactor_rules.predictive.shoulder]\nmin_on_s = inf\n": (
        "tactor_rules.predictive.shoulder.min_on_s: inf is not allowed"
    ),
    '[[tasks]]\nkind = "training"\nthreshold = inf\n': "tasks[0].threshold: inf is not allowed",
    "[learner]\nalpha = 1e300\n": "learner.alpha: must be in [0, 1]",
}


@pytest.mark.parametrize("text", PROTOCOL_ATTACKS)
def test_protocol_attacks_are_refused_at_load(tmp_path, text):
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=PROTOCOL_ATTACKS[text].replace("[", r"\[")):
        load_protocol(path)


def test_non_utf8_toml_is_a_message(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_bytes(b"\xff\xfe[arm]\n")
    err = _one_line_error(capsys, main(_session(tmp_path, "--protocol", str(path))))
    assert "not UTF-8" in err


def test_finiteness_is_checked_for_any_dataclass_built_from_a_mapping():
    from dataclasses import dataclass

    @dataclass
    class Device:  # a device config this module has never heard of
        timeout_s: float = 1.0
        gains: tuple[float, float] = (1.0, 1.0)

    assert from_mapping(Device, {"timeout_s": 2}).timeout_s == 2.0
    with pytest.raises(ConfigError, match=r"gains\[1\]: inf"):
        from_mapping(Device, {"gains": [1.0, float("inf")]})


def test_a_protocol_changed_in_code_is_checked_like_a_file():
    import dataclasses

    proto = load_protocol(None)
    bad = dataclasses.replace(proto, arm=dataclasses.replace(proto.arm, gravity=float("nan")))
    with pytest.raises(ConfigError, match="arm.gravity: nan"):
        bad.validate()


def test_session_seed_must_be_a_whole_number(tmp_path, capsys):
    err = _refusal(capsys, _session(tmp_path, "--seed", "-1"), exit_code=2)
    assert "--seed: -1 is too small" in err
    assert not (tmp_path / "subjects").exists()


@pytest.mark.parametrize("bad", ["S01\n", "S01\r", "S 01", "", "-x", "a" * 65, "S01/.."])
def test_subject_id_is_anchored(bad):
    with pytest.raises(ConfigError, match="not allowed"):
        check_subject_id(bad)


def test_an_id_differing_only_by_case_from_a_subject_is_refused(tmp_path, capsys):
    (tmp_path / "subjects" / "S01").mkdir(parents=True)
    code = main([*_session(tmp_path)[:2], "s01", *_session(tmp_path)[3:]])
    err = _one_line_error(capsys, code)
    assert "differs only by case" in err
    assert sorted(p.name for p in (tmp_path / "subjects").iterdir()) == ["S01"]


def test_a_device_that_fails_to_open_leaves_nothing_on_disk(tmp_path, capsys):
    code = main(
        [
            "session",
            "--subject",
            "S07",
            "--input",
            "di149:/dev/does-not-exist",
            "--subjects-dir",
            str(tmp_path / "subjects"),
            "--non-interactive",
            "--no-rerun",
        ]
    )
    _one_line_error(capsys, code)
    assert not (tmp_path / "subjects").exists()  # no S07/, no profile.toml, no subjects/


STUDY_ATTACKS = {
    ("--n", "-1"): "--n: -1 is too small",
    ("--n", "0"): "--n: 0 is too small",
    ("--workers", "-1"): "--workers: -1 is too small",
    ("--seed", "-1"): "--seed: -1 is too small",
    ("--task-seconds", "0.001"): "at least one control tick",
    ("--task-seconds", "inf"): "--task-seconds: inf: must be a positive, finite",
    ("--grid", "alpha=inf"): "values must be finite",
    ("--grid", "alpha=5"): "learner.alpha: must be in [0, 1]",
}


@pytest.mark.parametrize("args", STUDY_ATTACKS)
def test_study_arguments_are_checked_before_the_output_folder_exists(tmp_path, capsys, args):
    out = tmp_path / "out"
    err = _refusal(capsys, ["study", *args, "--out", str(out), "--no-analysis"])
    assert STUDY_ATTACKS[args] in err
    assert not out.exists()


CALIBRATE_ATTACKS = {
    ("--seconds", "nan"): "--seconds: nan: must be a positive, finite",
    ("--sweep-seconds", "inf"): "--sweep-seconds: inf: must be a positive, finite",
    ("--arm", "dxl:/dev/null", "--range-seconds", "nan"): "--range-seconds: nan: must be",
    # the simulated arm however it is spelled: the stick's calibration, not the arm's
    ("--arm", "SIM", "--input", "gamepad"): "calibrate supports di149[:PORT] only",
}


@pytest.mark.parametrize("args", CALIBRATE_ATTACKS)
def test_calibrate_arguments_are_refused_before_any_device_opens(tmp_path, capsys, args):
    argv = ["calibrate", "--input", "di149:/dev/null", *args, "--rig-name", "r",
            "--calibration-dir", str(tmp_path / "cal")]  # fmt: skip
    assert CALIBRATE_ATTACKS[args] in _refusal(capsys, argv)
    assert not (tmp_path / "cal").exists()


NUMBER_ATTACKS = [
    (["sweep", "--seconds", "nan"], "--seconds: nan: must be a positive, finite"),
    (["sweep", "--sweep-period", "0"], "--sweep-period: 0: must be a positive, finite"),
    (["sweep", "--stick", "nan"], "--stick: nan: must be from 0 to 1"),
    (["sweep", "--stick", "1.5"], "--stick: 1.5: must be from 0 to 1"),
    (["sweep", "--seed", "-1"], "--seed: -1 is too small"),
    (["devices", "--timeout", "nan"], "--timeout: nan: must be a positive, finite"),
    (["replay", "t.parquet", "--window", "inf"], "--window: inf: must be a positive, finite"),
    (["view", "x.rrd", "--web-port", "99999"], "--web-port: 99999 is too large"),
    (["view", "x.rrd", "--grpc-port", "-1"], "--grpc-port: -1 is too small"),
    (["bus-emulator", "--seed", "-5"], "--seed: -5 is too small"),
    (["calibrate", "--min-deadzone", "nan"], "--min-deadzone: nan: must be from 0 to 0.95"),
]


@pytest.mark.parametrize(("argv", "message"), NUMBER_ATTACKS, ids=lambda v: " ".join(v)[:40])
def test_numbers_on_the_command_line_are_refused_with_a_message(
    tmp_path, monkeypatch, capsys, argv, message
):
    """Each of these was a ValueError/ZeroDivisionError traceback once the command ran."""
    monkeypatch.chdir(tmp_path)
    for name in ("t.parquet", "x.rrd"):  # the positional file exists: the option is refused
        (tmp_path / name).write_bytes(b"")
    assert message in _refusal(capsys, argv, exit_code=2)  # argparse's own refusal


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--period", "nan", "--period: nan: must be a positive, finite number of seconds"),
        ("--supply", "inf", "--supply: inf: must be a positive, finite number of volts"),
        ("--supply", "0", "--supply: 0: must be a positive"),
    ],
)
def test_di149_emulator_refuses_non_finite_settings(capsys, option, value, message):
    assert message in _refusal(capsys, ["di149-emulator", option, value], exit_code=2)


POWER_ATTACKS = {
    ("--seed", "-1"): "--seed: -1 is too small",
    ("--workers", "0"): "--workers: 0 is too small",
    ("--replicates", "0"): "--replicates: 0 is too small",
    ("--task-seconds", "nan"): "--task-seconds: nan: must be a positive, finite",
    ("--alpha", "nan"): "--alpha: nan: must be a finite number, 0 < x < 1",
}


@pytest.mark.parametrize("args", POWER_ATTACKS)
def test_power_arguments_are_checked_before_the_output_folder_exists(tmp_path, capsys, args):
    out = tmp_path / "out"
    assert POWER_ATTACKS[args] in _refusal(capsys, ["power", *args, "--out", str(out)])
    assert not out.exists()


def test_demo_task_seconds_is_checked_before_the_output_folder_exists(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["demo", "--task-seconds", "0.001", "--out", str(out), "--no-rerun"])
    assert "at least one control tick" in _one_line_error(capsys, code)
    assert not out.exists()


def test_study_out_is_never_reused_nor_a_file(tmp_path):
    used = tmp_path / "used"
    used.mkdir()
    (used / "grid.csv").write_text("x")
    with pytest.raises(ConfigError, match="already holds an earlier run"):
        fresh_out_dir(used)
    assert not (tmp_path / "used-2").exists()
    afile = tmp_path / "f"
    afile.write_text("")
    with pytest.raises(ConfigError, match="is a file"):
        fresh_out_dir(afile)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert fresh_out_dir(empty) == empty


def test_grid_values_must_be_finite():
    with pytest.raises(ConfigError, match="finite"):
        parse_grid(["gamma=0.9,nan"])


# ---- --dask: fail fast, never a 30 s wait or an exabyte allocation --------------------------
def _serve(reply: bytes | None) -> tuple[socket.socket, str]:
    """A loopback server that answers each connection with ``reply`` (None: never speaks)."""
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(10)

    def accept() -> None:
        try:
            conn, _ = server.accept()
        except OSError:
            return
        with conn:
            if reply is not None:
                conn.sendall(reply)
            conn.settimeout(3)
            with contextlib.suppress(OSError):
                conn.recv(1)

    threading.Thread(target=accept, daemon=True).start()
    return server, f"tcp://127.0.0.1:{server.getsockname()[1]}"


@pytest.mark.parametrize(
    "reply", [b"HTTP/1.1 400 Bad Request\r\n\r\n", b"\xff" * 8, None], ids=["http", "huge", "mute"]
)
def test_dask_pointed_at_a_non_dask_server_fails_fast(reply):
    server, address = _serve(reply)
    with server, pytest.raises(ConfigError, match="not a Dask scheduler"):
        check_dask_address(address, timeout_s=1.0)


def test_dask_bad_addresses_are_named():
    free = socket.create_server(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()  # nothing listens there now
    with pytest.raises(ConfigError, match="no scheduler there"):
        check_dask_address(f"tcp://127.0.0.1:{port}")
    for bad in ("tcp://nohost", "http://127.0.0.1:8786", "tcp://127.0.0.1:99999"):
        with pytest.raises(ConfigError, match="--dask"):
            check_dask_address(bad)


def test_dask_real_scheduler_passes_the_check():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        check_dask_address(cluster.scheduler_address)


@pytest.mark.parametrize("case", ["folder", "txt", "exists", "with-no-plot"])
def test_replay_plot_misuse_is_refused_before_any_work(tmp_path, capsys, case):
    from xrm_teleop.experiment.recording import TrialRecorder
    from xrm_teleop.sim.loop import make_rig, run_trial
    from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

    rig = make_rig(ScriptedInput(sweep_script(2.0)))
    rig.recorder = TrialRecorder(tmp_path / "01-training", {"task": "training"}, rerun=False)
    run_trial(rig, 20)
    (tmp_path / "old.png").write_bytes(b"x")
    plot, extra = {
        "folder": (tmp_path, []),
        "txt": (tmp_path / "p.txt", []),
        "exists": (tmp_path / "old.png", []),
        "with-no-plot": (tmp_path / "p.png", ["--no-plot"]),
    }[case]
    argv = ["replay", str(tmp_path / "01-training.parquet"), "--plot", str(plot), *extra]
    assert "--plot" in _refusal(capsys, argv)
    assert (tmp_path / "old.png").read_bytes() == b"x"
