"""Issue #13: SIGKILL at chosen moments, corrupt files, and study workers outliving their
parent, tried on purpose (child processes; docs/reliability.md lists each attack)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from xrm_teleop.cli import main
from xrm_teleop.errors import DataError
from xrm_teleop.experiment.recording import repair_trials
from xrm_teleop.predict.learner import Learner, LearnerConfig, read_weights
from xrm_teleop.trial_file import read_trial_table

REPO = Path(__file__).resolve().parent.parent
CHILD = REPO / "tests" / "fault_child.py"
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}

# The writes of a session, in order: session.toml, trial 1 header, trial 1 table, weights,
# trial 2 header ... "replace:N" kills just before the N-th rename, "renamed:N" just after
# it (before the journal is removed or the next file starts), "claim:2" as task 2 begins.
MOMENTS = ["replace:2", "renamed:3", "replace:4", "claim:2", "renamed:5"]


@pytest.fixture(scope="module")
def killed_sessions(tmp_path_factory):
    """One child session per moment, run side by side, each SIGKILLed at its moment."""
    root = tmp_path_factory.mktemp("killed")
    procs = {
        moment: subprocess.Popen(
            [
                sys.executable,
                str(CHILD),
                "session",
                str(root / moment.replace(":", "-") / "subjects"),
                "--seconds",
                "1",
                "--no-rerun",
                "--kill-at",
                moment,
            ],
            cwd=REPO,
            env=ENV,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for moment in MOMENTS
    }
    codes = {m: p.wait(timeout=240) for m, p in procs.items()}
    return root, codes


@pytest.mark.parametrize("moment", MOMENTS)
def test_no_moment_leaves_an_unreadable_table(killed_sessions, moment):
    root, codes = killed_sessions
    assert codes[moment] == -signal.SIGKILL
    (folder,) = (root / moment.replace(":", "-") / "subjects" / "S01" / "sessions").iterdir()
    tables = sorted(folder.glob("*.parquet"))
    for path in tables:
        assert path.stat().st_size > 0, path
        columns, meta = read_trial_table(path)
        assert columns["tick"].tolist() == list(range(len(columns["tick"])))
    if (folder / "weights.npz").exists():
        Learner.load(folder / "weights.npz")  # never a torn weights file
    repair_trials(folder)
    for path in tables:
        pq.read_table(path)  # after the repair, pyarrow alone reads every table
    assert not [p for p in folder.iterdir() if p.name.endswith((".journal", ".tmp"))]
    if tables:  # and the session replays from its stick streams
        from xrm_teleop.devices.inputs import open_input
        from xrm_teleop.events import EventLog

        open_input(f"recorded:{folder}", EventLog()).close()


def test_sigkill_during_learner_save_never_leaves_a_damaged_file(tmp_path):
    path = tmp_path / "weights.npz"
    seen = 0
    for attempt in range(4):
        child = subprocess.Popen(
            [sys.executable, str(CHILD), "save", str(path)],
            cwd=REPO,
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
        )
        assert child.stdout.readline().strip() == b"ready"
        time.sleep(0.05 + 0.041 * attempt)  # a different moment of the save loop each time
        child.send_signal(signal.SIGKILL)
        child.wait(30)
        if path.exists():
            seen += 1
            weights, meta = read_weights(path)
            assert meta["extra"]["subject"] == "S01"
    assert seen > 0, "the child never finished one save"


def _learner_file(tmp_path: Path) -> Path:
    return Learner(LearnerConfig()).save(tmp_path / "weights.npz", subject="S01")


def _rewrite_npz(path: Path, weights, metadata_text: str) -> None:
    with path.open("wb") as fh:
        np.savez(fh, weights=weights, metadata=np.array(metadata_text))


def test_damaged_weights_files_are_clear_errors_naming_the_file(tmp_path):
    good = _learner_file(tmp_path)
    weights, meta = read_weights(good)
    cases = {
        "empty": lambda p: p.write_bytes(b""),
        "garbage": lambda p: p.write_bytes(b"not a zip at all"),
        "truncated": lambda p: p.write_bytes(good.read_bytes()[:300]),
        "metadata-not-json": lambda p: _rewrite_npz(p, weights, "{oops"),
        "metadata-a-list": lambda p: _rewrite_npz(p, weights, "[1, 2]"),
        "layout-a-string": lambda p: _rewrite_npz(p, weights, json.dumps({**meta, "layout": "x"})),
        "extra-a-list": lambda p: _rewrite_npz(p, weights, json.dumps({**meta, "extra": [1]})),
        "nan-weights": lambda p: _rewrite_npz(p, weights * np.nan, json.dumps(meta)),
        "bad-alpha": lambda p: _rewrite_npz(p, weights, json.dumps({**meta, "alpha": 1e300})),
    }
    for name, damage in cases.items():
        path = tmp_path / f"{name}.npz"
        damage(path)
        with pytest.raises(DataError) as exc:
            Learner.load(path)
        assert str(path) in str(exc.value), name


def test_resume_with_a_damaged_weights_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "weights.npz"
    bad.write_bytes(b"")
    code = main(
        [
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
            "--tasks",
            "predictive",
            "--weights",
            str(bad),
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback" not in err
    assert f"{bad}: not a learner weights file (empty file)" in err
    assert not (tmp_path / "subjects").exists() or not list((tmp_path / "subjects").iterdir())


def _killed_session(tmp_path: Path, moment: str) -> Path:
    """One child session SIGKILLed at ``moment``; its session folder."""
    subjects = tmp_path / "subjects"
    code = subprocess.run(
        [sys.executable, str(CHILD), "session", str(subjects), "--seconds", "1", "--no-rerun",
         "--kill-at", moment],
        cwd=REPO, env=ENV, capture_output=True, timeout=240,
    ).returncode  # fmt: skip
    assert code == -signal.SIGKILL
    (folder,) = (subjects / "S01" / "sessions").iterdir()
    return folder


def test_a_kill_between_the_final_writes_fsync_and_its_rename_keeps_the_whole_table(tmp_path):
    """Issue #20 item 10: the complete copy was in .tmp, and the repair used to drop it."""
    folder = _killed_session(tmp_path, "replace:3")  # trial 1's final table, before rename
    table = folder / "01-training.parquet"
    assert (folder / "01-training.parquet.tmp").exists()
    columns, meta = read_trial_table(table)  # header + journal: every row, not complete
    assert meta["complete"] is False and len(columns["tick"]) == 20
    assert repair_trials(folder) == [table]
    columns, meta = read_trial_table(table)
    assert meta["complete"] is True and columns["tick"].tolist() == list(range(20))
    assert pq.read_table(table).num_rows == 20
    assert not [p for p in folder.iterdir() if p.name.endswith((".journal", ".tmp"))]


def _kill_in_the_final_write(subjects: Path) -> Path | None:
    """`xrm-teleop session` (5 s realtime training), SIGKILLed from outside the moment its
    final table's ``.tmp`` appears (the trial's header table was there before it: not the
    header's own write); its session folder, or None if the write was over before a look."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "xrm_teleop", "session", "--subject", "S01", "--input",
         "sim:sim-01", "--non-interactive", "--no-rerun", "--clock", "realtime",
         "--task-seconds", "5", "--tasks", "training", "--subjects-dir", str(subjects)],
        cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    header_seen = False
    try:
        while proc.poll() is None:
            sessions = list((subjects / "S01" / "sessions").glob("*"))
            if not sessions:
                time.sleep(0.01)
                continue
            table = sessions[0] / "01-training.parquet"
            tmp = table.with_name(table.name + ".tmp")
            if tmp.exists() and header_seen:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(30)
                return sessions[0]
            header_seen = header_seen or (table.exists() and not tmp.exists())
            if header_seen:
                time.sleep(0.0002)  # the final write lasts milliseconds
            else:
                time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
    return None


def test_a_kill_during_the_final_write_keeps_every_tick(tmp_path):
    """Issue #20 item 10, as it happens: kill -9 while the final table is being written (its
    .tmp not yet whole). Before, the journal held the rows up to the last 1 s flush only:
    82 of 100 ticks after the repair (measured), the last 0.9 s of a finished trial gone."""
    for attempt in range(5):
        folder = _kill_in_the_final_write(tmp_path / f"try{attempt}")
        if folder is not None:
            break
    else:
        pytest.fail("the final write was never caught under way in 5 sessions")
    table = folder / "01-training.parquet"
    repair_trials(folder)  # as `view`, `analyze` and `replay` do
    columns, meta = read_trial_table(table)
    assert columns["tick"].tolist() == list(range(100))  # 5 s at 20 Hz: every tick
    assert pq.read_table(table).num_rows == 100
    assert not [p for p in folder.iterdir() if p.name.endswith((".journal", ".tmp"))]


@pytest.mark.parametrize("moment", ["tear:weights.npz.tmp:1", "tear:events.jsonl:6"])
def test_the_repair_cleans_a_torn_weights_file_and_a_torn_event_line(tmp_path, moment):
    folder = _killed_session(tmp_path, moment)
    events = folder / "events.jsonl"
    if "weights" in moment:
        assert (folder / "weights.npz.tmp").exists()
    else:
        assert not events.read_bytes().endswith(b"\n")  # killed inside a line
    if "weights" in moment:
        repair_trials(folder / "01-training.parquet")  # `view` of one trial repairs its folder
    else:
        repair_trials(folder.parent.parent.parent)  # the subjects folder, as `analyze` does
    assert not (folder / "weights.npz.tmp").exists()
    if (folder / "weights.npz").exists():
        Learner.load(folder / "weights.npz")
    text = events.read_text()
    assert text.endswith("\n")
    assert all(json.loads(line) for line in text.splitlines())


def test_the_repair_leaves_a_live_sessions_folder_alone(tmp_path):
    from xrm_teleop.durable import DiskGuard
    from xrm_teleop.experiment.folders import EventFile

    folder = tmp_path / "session"
    folder.mkdir()
    (folder / "weights.npz.tmp").write_bytes(b"half")  # as if being written right now
    sink = EventFile(folder / "events.jsonl", DiskGuard())
    try:
        assert repair_trials(tmp_path) == []
        assert (folder / "weights.npz.tmp").exists()
    finally:
        sink.close()
    repair_trials(tmp_path)
    assert not (folder / "weights.npz.tmp").exists()


def test_learner_save_is_atomic_and_refuses_nan(tmp_path):
    path = _learner_file(tmp_path)
    before = path.read_bytes()
    learner = Learner(LearnerConfig(), np.full(LearnerConfig().n_features, np.nan))
    with pytest.raises(DataError, match="not finite"):
        learner.save(path)
    assert path.read_bytes() == before
    assert not (tmp_path / "weights.npz.tmp").exists()


# ---- study workers die with their parent -------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_sigkill_of_study_takes_its_workers_with_it(tmp_path):
    out = tmp_path / "study"
    study = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "xrm_teleop",
            "study",
            "--n",
            "4",
            "--workers",
            "2",
            "--task-seconds",
            "120",
            "--no-rerun",
            "--no-analysis",
            "--out",
            str(out),
        ],
        cwd=REPO,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        give_up = time.monotonic() + 120  # a guard against hanging, not a timing assertion
        # both workers inside a trial (its journal exists), the other two jobs queued
        while time.monotonic() < give_up and len(list(out.glob("subjects/*/*/*/*.journal"))) < 2:
            time.sleep(0.05)
        workers = [p for p in _children(study.pid) if "spawn_main" in _cmdline(p)]
        assert len(workers) == 2, "the study never started its workers"
    finally:
        study.send_signal(signal.SIGKILL)
        study.wait(30)
    give_up = time.monotonic() + 30
    while time.monotonic() < give_up and any(_alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers), "workers outlived the study"
    # they stopped at once: no queued subject started, the running ones closed incomplete
    sessions = list(out.glob("subjects/*/sessions/*"))
    assert len(sessions) == 2
    for path in out.glob("subjects/*/sessions/*/*.parquet"):
        assert read_trial_table(path)[1]["complete"] is False
    # one SIGTERM each (the kernel's), so the close ran to its end: plain tables, no journal
    # (the kernel may signal an orphan more than once: a second SIGTERM would cut this short)
    assert not list(out.glob("subjects/*/sessions/*/*.journal"))


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def test_parent_watch_ends_a_worker_without_pdeathsig():
    """The portable fallback: a worker whose parent changed SIGTERMs itself and exits."""
    code = (
        "import xrm_teleop.experiment.lifetime as L\n"
        "L.POLL_S = 0.02\n"
        "L._parent_pid = -1\n"  # never our parent: as if it had died
        "from xrm_teleop import stops\n"
        "stops.install(when_idle=L._exit_if_orphaned)\n"  # as die_with_parent does
        "L._watch_parent()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, timeout=30)
    assert done.returncode == 3


# ---- concurrent runs ----------------------------------------------------------------------
def test_concurrent_sessions_never_share_a_folder(tmp_path):
    from concurrent.futures import ThreadPoolExecutor
    from datetime import UTC, datetime

    from xrm_teleop.experiment.folders import new_session_dir

    now = datetime(2024, 1, 1, tzinfo=UTC)  # the same second for all of them
    with ThreadPoolExecutor(8) as pool:
        folders = list(pool.map(lambda _: new_session_dir(tmp_path / "S01", now), range(8)))
    assert len(set(folders)) == 8


def test_two_recorders_racing_for_one_stem_cannot_both_win(tmp_path):
    from xrm_teleop.experiment.recording import TrialRecorder

    first = TrialRecorder(tmp_path / "01-training", {"task": "training"}, rerun=False)
    with pytest.raises(DataError, match="already exists"):
        TrialRecorder(tmp_path / "01-training", {"task": "training"}, rerun=False)
    assert first.close(complete=True)


def test_repair_leaves_a_trial_being_recorded_alone(tmp_path):
    from xrm_teleop.experiment.recording import TrialRecorder
    from xrm_teleop.sim.loop import make_rig, tick
    from xrm_teleop.sim.scripted import ScriptedInput, sweep_script

    rig = make_rig(ScriptedInput(sweep_script(2.0)))
    rig.recorder = TrialRecorder(tmp_path / "t", {"task": "x"}, rerun=False)
    for k in range(30):
        tick(rig, k, k * 0.05)
    rig.recorder.flush()
    assert repair_trials(tmp_path) == []  # `analyze` run during a session changes nothing
    assert (tmp_path / "t.parquet.journal").exists()
    assert rig.recorder.close(complete=True)
    assert read_trial_table(tmp_path / "t.parquet")[1]["complete"] is True
