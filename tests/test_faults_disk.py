"""Issue #13, data loss: a disk that fills up or fails mid-session, tried on purpose.

The session tests fill a real 3 MB tmpfs from a child process at a chosen control tick
(root and mount(8) needed: skipped without them, and the mount never outlives the test).
The unit tests inject ENOSPC/EIO into the writes themselves and need nothing special.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from xrm_teleop.durable import AppendFile, DiskGuard, atomic_write
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.folders import EventFile
from xrm_teleop.predict.learner import Learner
from xrm_teleop.trial_file import read_trial_table

REPO = Path(__file__).resolve().parent.parent
CHILD = REPO / "tests" / "fault_child.py"
TASKS = ["01-training", "02-no_feedback", "03-reactive", "04-predictive"]


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs at tmp_path/disk, unmounted afterwards whatever happens."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) for a small tmpfs")
    disk = tmp_path / "disk"
    disk.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        if subprocess.run(["umount", str(disk)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def _session_child(disk: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    return subprocess.run(
        [sys.executable, str(CHILD), "session", str(disk / "subjects"), *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


def _session_folder(disk: Path) -> Path:
    (folder,) = (disk / "subjects" / "S01" / "sessions").iterdir()
    return folder


def test_full_disk_mid_training_loses_nothing_once_space_returns(small_disk):
    # 200 ticks per task: full from tick 100 of training to tick 100 of the reactive task
    done = _session_child(small_disk, "--fill-at", "100", "--free-at", "500")
    assert "FILLED at 100" in done.stdout and "FREED at 500" in done.stdout
    assert "Traceback" not in done.stderr
    assert done.returncode == 0, done.stderr[-2000:]
    assert "COMPLETE True" in done.stdout  # tasks 2-4 ran; nothing ended the session
    folder = _session_folder(small_disk)
    for stem in TASKS:
        table = pq.read_table(folder / f"{stem}.parquet")  # pyarrow alone
        meta = json.loads(table.schema.metadata[b"xrm_teleop"])
        assert meta["complete"] is True, stem
        assert table.column("tick").to_pylist() == list(range(200)), stem
        assert (folder / f"{stem}.rrd").stat().st_size > 0, stem  # rebuilt from memory
    learner = Learner.load(folder / "weights.npz")
    assert learner.saved_metadata["extra"]["trained_on"] == "01-training.parquet"
    assert sorted(p.name for p in folder.iterdir() if ".tmp" in p.name or "journal" in p.name) == []
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert kinds.count("task_start") == 4 and kinds.count("task_end") == 4
    messages = [e["message"] for e in events if e["kind"] == "warning"]
    assert sum("cannot write events.jsonl" in m for m in messages) == 1  # warned once
    assert any("01-training.parquet written after" in m for m in messages)
    # the end says what happened to each file
    assert "Disk errors during the session" in done.stderr
    assert "Written after a disk error" in done.stderr


def test_disk_full_to_the_end_says_what_was_not_written_and_how_to_resume(small_disk):
    done = _session_child(small_disk, "--fill-at", "100", "--no-rerun")
    assert "Traceback" not in done.stderr
    assert done.returncode == 1
    assert "COMPLETE False" in done.stdout
    err = done.stderr
    assert "NOT written" in err
    assert "01-training.parquet: 200 rows in memory" in err
    assert "weights.npz" in err
    assert "Free some disk space first" in err
    assert "--tasks training,no_feedback,reactive,predictive" in err  # nothing counted done
    folder = _session_folder(small_disk)
    for path in folder.glob("*.parquet"):  # whatever is on disk reads, marked incomplete
        assert read_trial_table(path)[1]["complete"] is False
        assert path.stat().st_size > 0
    # issue #20 item 11: the closing summary lists what is on disk, with the rows there
    # (before: "01-training.parquet (200 ticks)" of a table that was not on disk)
    listed = {
        name: int(rows)
        for name, rows, _ in (line.split()[1:] for line in done.stdout.splitlines()
                              if line.startswith("LISTED"))
    }  # fmt: skip
    on_disk = {p.name: len(read_trial_table(p)[0]["tick"]) for p in folder.glob("*.parquet")}
    assert on_disk and listed == on_disk
    kept = err.split("Kept in", 1)[1].split("\n", 1)[0]
    for name, rows in on_disk.items():
        assert f"{name} ({rows} ticks, incomplete" in kept
    assert "200 ticks" not in kept
    assert not list(folder.glob("*.tmp"))
    assert not [p for p in folder.iterdir() if p.suffix == ".rrd" and p.stat().st_size == 0]


# ---- the write policy itself, with faults injected (no root needed) -----------------------
class Refusing:
    """durable.write_all that writes half of what it is given, then fails, while ``on``."""

    def __init__(self, monkeypatch, error: int = errno.ENOSPC) -> None:
        import xrm_teleop.durable as durable

        self.on = True
        real = durable.write_all

        def write_all(fd, data):
            if self.on:
                view = memoryview(data)
                os.write(fd, view[: len(view) // 2])  # a torn record, as a real disk leaves
                raise OSError(error, os.strerror(error))
            real(fd, data)

        monkeypatch.setattr(durable, "write_all", write_all)


def test_events_file_keeps_lines_in_order_through_a_full_disk(tmp_path, monkeypatch):
    disk = Refusing(monkeypatch)
    events = EventLog()
    guard = DiskGuard(events)
    sink = EventFile(tmp_path / "events.jsonl", guard)
    events.subscribe(sink)
    for i in range(5):
        events.emit("mark", f"m{i}")  # never raises, though every write fails
    warnings = [e for e in events.events if e.kind == "warning"]
    assert len(warnings) == 1 and "events.jsonl" in warnings[0].message
    assert (tmp_path / "events.jsonl").read_text() == ""  # torn halves cut off again
    disk.on = False
    events.emit("mark", "m5")
    sink.close()
    lines = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [x["message"] for x in lines if x["kind"] == "mark"] == [f"m{i}" for i in range(6)]
    assert guard.clean is False and not guard.pending


def test_a_torn_journal_batch_is_cut_back_and_the_rows_written_once(tmp_path, monkeypatch):
    from xrm_teleop.experiment.recording import TrialRecorder, repair_trial
    from xrm_teleop.signals import Cue, JointCommand, Prediction, StickSample
    from xrm_teleop.sim.servo import ServoBank

    readings = ServoBank().read((0.0,) * 4, (0.0,) * 4, (0.0,) * 4, 0.05, False)
    recorder = TrialRecorder(tmp_path / "t", {"task": "training"}, rerun=False)

    def log(ticks: range) -> None:
        for k in ticks:
            recorder.log(k, k * 0.05, StickSample(), JointCommand(0, 0.0), readings,
                         Prediction(), Cue(), False)  # fmt: skip

    def ticks_after_a_kill() -> list[int]:
        """The ticks a SIGKILL now would leave readable (a copy of the files, repaired)."""
        killed = tmp_path / f"killed-{len(recorder)}"
        killed.mkdir()
        for p in (recorder.parquet_path, recorder.journal_path):
            shutil.copy(p, killed / p.name)
        assert repair_trial(killed / "t.parquet") is True
        return read_trial_table(killed / "t.parquet")[0]["tick"].tolist()

    log(range(10))
    assert recorder.flush() is True
    good_size = recorder.journal_path.stat().st_size
    disk = Refusing(monkeypatch)
    log(range(10, 20))
    assert recorder.flush() is False  # half the batch reached the disk, then ENOSPC
    assert recorder.journal_path.stat().st_size == good_size  # the torn half cut off again
    # what a SIGKILL now would leave: the journal cut back to its last whole batch
    assert ticks_after_a_kill() == list(range(10))
    disk.on = False
    log(range(20, 30))
    assert recorder.flush() is True
    # the retried batch follows the good one directly: no hole, no copy of the torn half
    assert ticks_after_a_kill() == list(range(30))
    recorder.close(True)
    assert read_trial_table(tmp_path / "t.parquet")[0]["tick"].tolist() == list(range(30))


def test_whole_files_are_replaced_atomically_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "session.toml"
    atomic_write(path, b"old")
    real = os.replace

    def failing_replace(src, dst):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "replace", failing_replace)
    guard = DiskGuard()
    assert guard.write_file(path, b"new") is False
    assert path.read_bytes() == b"old"
    assert not (tmp_path / "session.toml.tmp").exists()
    assert "session.toml: 3 bytes in memory" in guard.report()
    monkeypatch.setattr(os, "replace", real)
    assert guard.retry_all() is True
    assert path.read_bytes() == b"new"


def test_append_file_never_raises_on_a_full_device(tmp_path):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    guard = DiskGuard()
    f = AppendFile(Path("/dev/full"), guard)
    f.append("x\n")
    f.append("y\n")
    assert "2 lines in memory" in guard.report()
    f.close()


def test_whole_files_wait_for_the_task_boundary_not_the_tick():
    class Item:
        def __init__(self, name: str, heavy: bool) -> None:
            self.path, self.heavy, self.tries = Path(name), heavy, 0

        def retry(self) -> None:
            self.tries += 1
            raise OSError(errno.ENOSPC, "full")

        def describe(self) -> str:
            return "in memory"

    guard = DiskGuard()
    table, weights = Item("01-training.parquet", True), Item("weights.npz", False)
    guard.attempt(table)
    guard.attempt(weights)
    guard.retry_all(heavy=False)  # what a flush inside the tick does
    assert (table.tries, weights.tries) == (1, 2)
    guard.retry_all()  # between tasks
    assert (table.tries, weights.tries) == (2, 3)
