"""Every documented command runs as written (issue 21): each fenced shell block of README.md and
docs/*.md that holds an ``xrm-teleop`` line.

- fast: every such line is a command line the real parser accepts;
- slow (``make test-all``): each block runs in a shell, in a terminal (tmux), in a scratch
  folder, with tasks of a few seconds (``tests/doc_commands.py``), the DI-149, sleeve and AX-12
  bus emulators where it names hardware, Xvfb for a window and SDL's disk driver for sound; a
  person's keys (Enter at each task, the calibration's seven steps) are typed as they are asked
  for. Only what this machine cannot stand in for (a gamepad) is skipped, by name.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import sys
import time
from pathlib import Path

import display_helpers
import pytest
from doc_commands import LOOK, NOT_HERE, ROOT, blocks
from tmux_helpers import CALIBRATION_MOVES, TmuxWindows

BLOCKS = blocks()
WRAPPER = Path(__file__).resolve().parent / "doc_commands.py"


def test_the_docs_hold_commands_to_check():
    files = {b.file.name for b in BLOCKS}
    assert "README.md" in files
    assert sum(len(b.commands()) for b in BLOCKS) >= 10


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.name)
def test_each_documented_command_is_a_command_line_the_parser_takes(block, tmp_path, monkeypatch):
    from xrm_teleop.cli import build_parser

    # the files a block names are made by its earlier lines (or by the person): here, present
    monkeypatch.chdir(tmp_path)
    for argv in block.commands():
        for word in argv:
            if word.endswith(".toml") and "/" not in word:
                (tmp_path / word).write_text("")
        if argv[1] in ("view", "analyze") and len(argv) > 2 and not argv[2].startswith("-"):
            (tmp_path / argv[2]).mkdir(parents=True, exist_ok=True)  # what the session wrote
    for argv in block.commands():
        args = argv[1:]
        parser = build_parser(args[0])
        try:
            parser.parse_args(args)
        except SystemExit as exc:
            pytest.fail(f"{block.name}: `{shlex.join(argv)}` is refused by the parser ({exc})")


# ---- running them ---------------------------------------------------------------------------
Tmux = TmuxWindows  # a private tmux server; windows by name (tests/tmux_helpers.py)


def python(*args: str) -> str:
    return shlex.join([sys.executable, "-m", "xrm_teleop", *args])


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Emulators for the hardware the docs name, in a private tmux server, and an X display."""
    if shutil.which("tmux") is None:
        pytest.skip("needs tmux")
    base = tmp_path_factory.mktemp("lab")
    socket = Path("/tmp") / f"xrm-doc-{os.getpid()}"
    tmux = Tmux(socket)
    env = {"SDL_AUDIODRIVER": "dummy", "SDL_VIDEODRIVER": "dummy", "PYTHONPATH": str(ROOT)}
    stack = contextlib.ExitStack()
    try:
        tmux.start("emu", python("di149-emulator", "--pattern", "keys", "--period", "1.2"), env)
        di149 = tmux.wait_for("emu", r"use --input di149:(\S+)").group(1)
        tmux.start("sleeve", python("sleeve-emulator", "--no-live"), env)
        sleeve = tmux.wait_for("sleeve", r"--tactors sleeve:(\S+)").group(1)
        tmux.start("bus", python("bus-emulator"), env)
        bus = tmux.wait_for("bus", r"(/dev/pts/\d+)").group(1)
        display = stack.enter_context(display_helpers.xvfb())
        yield {
            "tmux": tmux,
            "base": base,
            "display": display,
            "hardware": {"di149": di149, "sleeve": sleeve, "dxl": bus},
        }
    finally:
        tmux.close()
        stack.close()


@pytest.fixture(scope="module")
def dask_scheduler():
    """A real Dask scheduler with two worker processes, on a free port (the docs' 8786 may be
    someone else's here)."""
    distributed = pytest.importorskip("distributed", reason="--dask needs dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        yield cluster.scheduler_address


def drive(lab: dict, window: str, timeout_s: float) -> str:
    """Be the person at the block's terminal until its shell ends: Enter at every task's start
    prompt, the stick and Enter at every calibration step; the whole screen at the end."""
    tmux: Tmux = lab["tmux"]
    started = steps = 0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        screen = tmux.screen(window)
        if "BLOCK-EXIT=" in screen:
            return screen
        prompts = screen.count("Enter or s to start")
        if prompts > started:
            started = prompts
            tmux.keys(window, "Enter")
        done = len(re.findall(r"Step \d/7: .*[pP]ress Enter", screen))
        if done > steps:
            steps = done
            step = int(re.findall(r"Step (\d)/7", screen)[-1])
            key, status = CALIBRATION_MOVES[step]
            tmux.keys("emu", key)
            tmux.wait_for("emu", rf"stick: {status}")
            tmux.keys(window, "Enter")
        time.sleep(0.2)
    raise AssertionError(f"the block did not end within {timeout_s:g} s:\n{tmux.screen(window)}")


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.name)
def test_each_documented_block_runs_as_written(block, lab, tmp_path, request):
    text = "\n".join(block.lines)
    hw = dict(lab["hardware"])
    if "--dask" in text:
        hw["dask"] = request.getfixturevalue("dask_scheduler")
    work = tmp_path / "work"
    work.mkdir()
    # a block run from a clone's root may name the repository's scripts (python scripts/...)
    (work / "scripts").symlink_to(ROOT / "scripts")
    (work / "rig.toml").write_text(
        f'[di149]\nport = "{hw["di149"]}"\n[sleeve]\nurl = "{hw["sleeve"]}"\n'
    )
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    wrapper = bin_dir / "xrm-teleop"
    wrapper.write_text(
        f'#!/bin/sh\nexec {shlex.quote(sys.executable)} {shlex.quote(str(WRAPPER))} "$@"\n'
    )
    wrapper.chmod(0o755)
    script = tmp_path / "block.sh"
    script.write_text(block.script())
    env = {
        "PATH": f"{bin_dir}:{Path(sys.executable).parent}:{os.environ['PATH']}",
        "XRM_DOC_REAL": str(Path(sys.executable).parent / "xrm-teleop"),
        "XRM_DOC_HARDWARE": json.dumps(hw),
        "XDG_CONFIG_HOME": str(tmp_path / "config"),
        "SDL_AUDIODRIVER": "disk",
        "SDL_DISKAUDIOFILE": str(tmp_path / "speakers.raw"),
        "SDL_VIDEODRIVER": "dummy",
        "DISPLAY": lab["display"] or "",
        "PYTHONPATH": str(ROOT),
    }
    if ("--view" in text or "--gui" in text) and not lab["display"]:
        pytest.skip("a window needs Xvfb")
    window = f"b{abs(hash(block.name)) % 10**6}"
    command = f"cd {shlex.quote(str(work))} && bash {shlex.quote(str(script))}"
    lab["tmux"].start(window, f"sh -c {shlex.quote(command)}; echo BLOCK-EXIT=$?", env)
    screen = drive(lab, window, timeout_s=800)
    ran = re.findall(r"DOC-RUN: (.*)", screen)
    skipped = re.findall(r"DOC-SKIP: (.*)", screen)
    assert "BLOCK-EXIT=0" in screen, f"{block.name} failed:\n{screen[-4000:]}"
    assert len(ran) == len(block.commands()), screen[-4000:]
    assert set(skipped) <= {*NOT_HERE, LOOK}, skipped
