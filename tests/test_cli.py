"""The command line: every subcommand builds, and the quick ones run."""

import pytest

from xrm_teleop.cli import SUBCOMMANDS, build_parser, main


def test_every_subcommand_has_help(capsys):
    for name in SUBCOMMANDS:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "usage: xrm-teleop" in capsys.readouterr().out


def test_sweep_prints_the_servo_table_and_a_snapshot(tmp_path, capsys):
    assert main(["sweep", "--seconds", "4", "--snapshot", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "Shoulder AX-12A by position bin" in out
    assert (tmp_path / "s.png").stat().st_size > 1000


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:  # argparse's refusal: the usage and one line
        main(
            [
                "session",
                "--subject",
                "../x",
                "--input",
                "keyboard",
                "--non-interactive",
                "--subjects-dir",
                str(tmp_path),
            ]
        )
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "argument --subject: '../x' is not allowed as a subject ID" in err
    assert "Traceback" not in err
    assert build_parser().prog == "xrm-teleop"
