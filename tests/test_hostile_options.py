"""Issue #20: every command's every option, driven with hostile values.

The options come from the real parsers (``xrm_teleop.cli.build_parser``), so an option added
later is attacked without editing this file. What a value must be is read from its argparse
type (``cli/args.py``): a bounded number (``.limit``), a choice, a file to read, a folder or
file to write, a name, free text. Each attack runs the real command line (``main(argv)``, in a
child forked from ``hostile_runner.py``) from a fresh folder holding the fixtures, and must
end with: no traceback, no hang, a non-zero exit, one last line naming the option (or the
value), and nothing written anywhere under the test's folder.

The default run tries every option with its kind's fixed hostile values plus a bounded number
of hypothesis draws; ``-m slow`` (``make test-all``) draws many more.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import re
import socket
import stat
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from xrm_teleop.cli import SUBCOMMANDS, build_parser

RUNNER = Path(__file__).with_name("hostile_runner.py")
HANG_S = 30.0  # a refusal takes well under a second; this only tells a hang from a slow box

# What each command needs to start at all (its required arguments), chosen so that the run is
# short and writes only under the test's folder if a hostile value were ever let through.
# {fx} is the fixtures folder, {cwd} the attack's own folder.
BASELINE: dict[str, list[str]] = {
    "demo": ["--task-seconds", "0.5", "--no-rerun", "--out", "{cwd}/out"],
    "sweep": ["--seconds", "0.5"],
    "session": [
        "--subject", "S01", "--input", "sim:sim-01", "--non-interactive", "--no-rerun",
        "--task-seconds", "0.5", "--subjects-dir", "{cwd}/subjects",
    ],  # fmt: skip
    "study": ["--n", "1", "--task-seconds", "0.5", "--no-analysis", "--no-rerun", "--out",
              "{cwd}/out"],  # fmt: skip
    "power": ["--n", "2", "--replicates", "1", "--task-seconds", "0.5", "--out", "{cwd}/out"],
    "devices": [],
    "calibrate": [],  # no DI-149 here: were a value let through, it would find none
    "di149-emulator": [],
    "sleeve-emulator": [],
    "bus-emulator": [],
    "view": ["{fx}/session"],
    "replay": ["{fx}/session/01-training.parquet", "--no-plot"],
    "analyze": ["{fx}/session"],
}


@dataclass(frozen=True)
class Option:
    command: str
    flag: str  # "--seed", or the positional's name
    positional: bool
    kind: str  # number, list, choice, input, output folder, output file, name, text
    parse: object  # the argparse type (or None)
    choices: tuple = ()

    def __str__(self) -> str:
        return f"{self.command} {self.flag}"


def _kind(action: argparse.Action) -> str:
    parse = action.type
    if getattr(parse, "path_role", None):
        return parse.path_role
    if action.choices is not None or getattr(parse, "choices", None):
        return "choice"
    if getattr(parse, "limit", None) is not None:
        return "list" if getattr(parse, "__name__", "").startswith("list of") else "number"
    name = getattr(parse, "__name__", "")
    if name in ("subject ID", "rig name"):
        return "name"
    if parse is None or parse is str:
        return "unchecked"
    return "text"


def all_options() -> list[Option]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    out = []
    for command, sp in sub.choices.items():
        for action in sp._actions:
            if isinstance(action, argparse._HelpAction) or action.nargs == 0:
                continue  # flags take no value (their misuse is tested by hand, below)
            flag = action.option_strings[-1] if action.option_strings else action.dest
            choices = tuple(action.choices or getattr(action.type, "choices", ()) or ())
            out.append(
                Option(command, flag, not action.option_strings, _kind(action), action.type,
                       choices)  # fmt: skip
            )
    return out


OPTIONS = all_options()


def test_every_option_has_a_checking_type():
    """A value with no type reaches the command unchecked: every option says what it takes."""
    unchecked = [str(o) for o in OPTIONS if o.kind == "unchecked"]
    assert not unchecked, f"give these a type from xrm_teleop/cli/args.py: {unchecked}"
    assert set(BASELINE) == set(SUBCOMMANDS), "add the new command's baseline to BASELINE"


# ---- hostile values per kind ---------------------------------------------------------------
SPECIALS = ("fifo", "/dev/zero", "/dev/null", "folder", "socket", "link-to-zero")
TEXT_HOSTILE = ["", " x", "x\ny", "é☃", "../../x", "a" * 5000, "nan", "-1"]
NAME_HOSTILE = ["", "S01\n", "../../x", "é", "a" * 65, "-x"]
NUMBER_TEXT = ["nan", "inf", "-inf", "", "0x10", "１"]


def _outside(limit) -> list[str]:
    """Numbers just outside the range, and far outside it."""
    lo, hi = limit.lo, limit.hi
    values = [hi + max(1, abs(hi)) * 1e-6 if isinstance(hi, float) else hi + 1, 10**30, lo - 1]
    if limit.lo_open:
        values.append(lo)
    if limit.hi_open:
        values.append(hi)
    out = []
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            continue
        if not limit.admits(v):
            out.append(repr(v) if isinstance(v, float) else str(v))
    return out


def fixed_values(option: Option, fx: Path) -> list[str]:
    """The hostile values every option of this kind is tried with."""
    kind = option.kind
    if kind == "number":
        return NUMBER_TEXT + _outside(option.parse.limit)
    if kind == "list":
        bad = _outside(option.parse.limit)[:2]
        return ["", "1,,2", "0.1,nan", "inf", *bad]
    if kind == "choice":
        valid = {str(c) for c in option.choices}
        pool = ["", "nan", "é☃", "NONE"]
        return [v for v in pool if v not in valid]
    if kind == "input":
        return [str(fx / s) if "/" not in s else s for s in SPECIALS] + [
            "", str(fx / "missing.toml"), str(fx / "huge.toml"),
        ]  # fmt: skip
    if kind == "output folder":
        return ["", str(fx / "fifo"), "/dev/zero", str(fx / "garbage.bin" / "sub"),
                "/proc/xrm-nope/sub"]  # fmt: skip
    if kind == "output file":
        return ["", str(fx / "fifo"), str(fx / "folder"), str(fx / "garbage.bin"),
                "/proc/xrm-nope.png"]  # fmt: skip
    if kind == "name":
        return NAME_HOSTILE
    example = getattr(option.parse, "example", "")
    return TEXT_HOSTILE + mutations(example) + special_targets(example, fx)


NUMBER_SWAPS = ("nan", "1e400", "-1", "")


def mutations(example: str) -> list[str]:
    """A valid example with each number in it swapped for a hostile one (``alpha=0.1`` ->
    ``alpha=nan``, ``alpha=``; ``3@10`` -> ``3@-1``, ``@10``): what a grammar-blind string
    would rarely hit."""
    spans = [m.span() for m in re.finditer(r"\d+(?:\.\d+)?", example)]
    return [example[:a] + swap + example[b:] for a, b in spans for swap in NUMBER_SWAPS]


def special_targets(example: str, fx: Path) -> list[str]:
    """A ``kind:TARGET`` example aimed at special files (``recorded:FIFO``, ``sim:/dev/zero``)."""
    head, colon, _ = example.rpartition(":")
    if not colon or "://" in example:
        return []
    return [f"{head}:{fx / 'fifo'}", f"{head}:/dev/zero", f"{head}:{fx / 'folder'}"]


def hostile_strategy(option: Option, fx: Path) -> st.SearchStrategy[str]:
    """Random hostile values of the option's kind (beyond the fixed ones)."""
    fixed = st.sampled_from(fixed_values(option, fx))
    if option.kind == "number":
        limit = option.parse.limit
        floats = st.floats(allow_nan=True, allow_infinity=True).filter(
            lambda v: not (math.isfinite(v) and limit.admits(v))
        )
        ints = st.integers().filter(lambda v: not limit.admits(v))
        junk = st.text(st.characters(blacklist_categories=("Nd",)), min_size=1, max_size=8)
        return st.one_of(fixed, floats.map(repr), ints.map(str), junk.filter(_not_a_number))
    if option.kind in ("text", "name", "choice"):
        odd = st.text(
            st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
            max_size=40,
        ).filter(lambda v: not v.strip() or not v.isascii() or not v.isprintable())
        return st.one_of(fixed, odd)
    return fixed


def _not_a_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return True
    return False


# ---- the fixtures and the runner -----------------------------------------------------------
@pytest.fixture(scope="module")
def fixtures(tmp_path_factory) -> Path:
    from xrm_teleop.experiment.recording import TrialRecorder
    from xrm_teleop.sim.loop import make_rig, run_trial
    from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

    fx = tmp_path_factory.mktemp("hostile-fixtures")
    session = fx / "session"
    session.mkdir()
    rig = make_rig(ScriptedInput(sweep_script(2.0)))
    rig.recorder = TrialRecorder(session / "01-training", {"task": "training"}, rerun=False)
    run_trial(rig, 20)
    os.mkfifo(fx / "fifo")
    (fx / "folder").mkdir()
    (fx / "garbage.bin").write_bytes(b"\xff\xfe\x00garbage" * 10)
    with open(fx / "huge.toml", "wb") as fh:  # sparse: 5 GiB on paper, nothing on disk
        fh.truncate(5 << 30)
    os.symlink("/dev/zero", fx / "link-to-zero")
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(fx / "socket"))
    sock.close()
    (fx / "plot.txt").write_text("")
    return fx


def _matplotlib_cache() -> str:
    import matplotlib

    return matplotlib.get_cachedir()


class Runner:
    def __init__(self, home: Path) -> None:
        env = {
            **os.environ,
            "HOME": str(home),
            "XDG_CONFIG_HOME": str(home / ".config"),
            "SDL_VIDEODRIVER": "dummy",
            "SDL_AUDIODRIVER": "dummy",
            "PYGAME_HIDE_SUPPORT_PROMPT": "1",
            # the font cache where it is: not rebuilt under the test's HOME (10 s)
            "MPLCONFIGDIR": _matplotlib_cache(),
        }
        env.pop("DISPLAY", None)
        env.pop("WAYLAND_DISPLAY", None)
        self.proc = subprocess.Popen(
            [sys.executable, str(RUNNER)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=home,
        )
        assert json.loads(self.proc.stdout.readline()) == {"ready": True}

    def __call__(self, argv: list[str], cwd: Path) -> dict:
        request = {"argv": argv, "cwd": str(cwd), "timeout": HANG_S}
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(10)


@pytest.fixture(scope="module")
def attack(fixtures, tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile-runs")
    runner = Runner(root)
    counter = iter(range(10**9))
    timings: list[tuple[float, str]] = []

    def run(option: Option, value: str) -> None:
        cwd = root / f"run-{next(counter)}"
        cwd.mkdir()
        argv = attack_argv(option, value, fixtures, cwd)
        before = tree(root) | tree(fixtures)
        reply = parse_only(argv, cwd)  # in-process: argparse's refusals need no child
        if reply is None:  # the parser took it: the command itself must refuse it
            reply = runner(argv, cwd)
        after = tree(root) | tree(fixtures)
        by_command = "usage:" not in reply["stderr"]  # argparse's refusals show the usage
        timings.append((reply["seconds"], f"{option}={value!r}"[:80], by_command))
        check_refusal(option, value, argv, reply, before, after)
        cwd.rmdir()  # still empty: the next attack's tree walk stays short

    yield run
    runner.close()
    timings.sort(reverse=True)
    ran = sum(1 for *_, by_command in timings if by_command)
    print(f"\n{len(timings)} hostile command lines ({ran} refused by the command, the rest by "
          f"argparse); slowest refusals:")  # fmt: skip
    for seconds, what, _ in timings[:8]:
        print(f"  {seconds:6.2f} s  {what}")


def parse_only(argv: list[str], cwd: Path) -> dict | None:
    """argparse's refusal of ``argv`` as ``main`` would print it, or None if it parses (the
    types only check: they never write, and never block on a FIFO)."""
    err = io.StringIO()
    t0 = time.monotonic()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            build_parser(argv[0]).parse_args(argv)
    except SystemExit as exc:
        return {"code": exc.code, "stderr": err.getvalue(), "hung": False,
                "seconds": time.monotonic() - t0}  # fmt: skip
    finally:
        os.chdir(here)
    return None


def attack_argv(option: Option, value: str, fx: Path, cwd: Path) -> list[str]:
    """The command's baseline with ``option`` set to ``value`` (replacing the baseline's)."""
    base = [a.format(fx=fx, cwd=cwd) for a in BASELINE[option.command]]
    if option.positional:
        base = [a for a in base if a.startswith("-") or a in _option_values(base)]
        return [option.command, *base, "--", value]
    if option.flag in base:  # replace the baseline's value for this option
        i = base.index(option.flag)
        del base[i : i + 2]
    return [option.command, *base, f"{option.flag}={value}"]


def _option_values(argv: list[str]) -> set[str]:
    return {v for flag, v in zip(argv, argv[1:]) if flag.startswith("--")}


def tree(folder: Path) -> set[tuple]:
    """Every entry under ``folder``: path, type, and a file's size and mtime (what "nothing
    written" means)."""
    out = set()
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            st_ = os.lstat(p)
            if stat.S_ISDIR(st_.st_mode):  # a folder's mtime moves with a probe file
                out.add((p, st_.st_mode, 0, 0))  # made and removed at once: not "written"
            else:
                out.add((p, st_.st_mode, st_.st_size, st_.st_mtime_ns))
    return out


def check_refusal(option, value, argv, reply, before, after) -> None:
    what = f"{' '.join(map(repr, argv))}\n{reply['stderr'][-2000:]}"
    assert not reply["hung"], f"hung ({HANG_S:g} s): {what}"
    assert "Traceback" not in reply["stderr"], what
    assert reply["code"] not in (0, None), f"accepted: {what}"
    assert reply["code"] != 70, what  # the runner's code for an exception out of main()
    changed = sorted(p for p, *_ in after ^ before)
    assert not changed, f"wrote or removed {changed[:5]}: {what}"
    lines = [ln for ln in reply["stderr"].splitlines() if ln.strip()]
    assert lines, what
    last = lines[-1]
    assert last.startswith("xrm-teleop"), what
    flag = option.flag if not option.positional else f"argument {option.flag}"
    # the option, or the value (or a word of it: "dxl:/dev/x" as "cannot open /dev/x")
    words = [w for w in re.split(r"[\s:,=@]+", value) if len(w) >= 3]
    named = flag in last or (value.strip() and value.strip()[:40] in last)
    named = named or any(w[:40] in last for w in words)
    assert named, f"the last line names neither {flag} nor the value: {what}"


# ---- the tests -----------------------------------------------------------------------------
@pytest.mark.parametrize("option", OPTIONS, ids=str)
def test_fixed_hostile_values_are_refused(attack, fixtures, option):
    for value in fixed_values(option, fixtures):
        attack(option, value)


@settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_random_hostile_values_are_refused(attack, fixtures, data):
    option = data.draw(st.sampled_from(OPTIONS), label="option")
    attack(option, data.draw(hostile_strategy(option, fixtures), label="value"))


@pytest.mark.slow
@settings(
    max_examples=2000,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_many_random_hostile_values_are_refused(attack, fixtures, data):
    option = data.draw(st.sampled_from(OPTIONS), label="option")
    attack(option, data.draw(hostile_strategy(option, fixtures), label="value"))
