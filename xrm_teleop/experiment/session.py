"""A whole session: one subject, the protocol's tasks in order, every tick recorded.

``Session.run`` opens the rig (``rig_builder``), makes a fresh session folder (``folders``),
then runs each task: thresholds in force (``predict.thresholds``), the task's policy, a
``TrialRecorder``, ``sim.loop.run_trial``. After training it calibrates the thresholds and
saves the weights with the calibration (before anything waits on a person). A crash or a stop
(Ctrl-C, SIGTERM, SIGHUP: ``xrm_teleop.stops``) leaves every flushed tick readable, the trial
marked incomplete, and prints the command that resumes the session, also into the session
folder (``resume.txt``: after a hang-up there is no terminal to print it on). A device that is
lost or failing is carried into the metadata (``device_faults``) of every trial it overlaps.
"""

from __future__ import annotations

import contextlib
import shlex
import shutil
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from xrm_teleop import stops
from xrm_teleop.config import to_mapping
from xrm_teleop.devices.arm import ArmFault
from xrm_teleop.devices.contract import FirstTickCheck
from xrm_teleop.devices.inputs import input_scheme
from xrm_teleop.devices.inputs.simulated import simulated_profile_path
from xrm_teleop.devices.spec import DeviceSpec
from xrm_teleop.durable import DiskGuard
from xrm_teleop.errors import ConfigError, DataError, XrmError
from xrm_teleop.events import EventLog
from xrm_teleop.experiment.folders import (
    EventFile,
    check_subject_case,
    check_subject_id,
    check_writable,
    new_session_dir,
    software_versions,
    urdf_digests,
    write_human_profile,
    write_session_toml,
)
from xrm_teleop.experiment.protocol import (
    Protocol,
    TaskSpec,
    load_protocol,
    protocol_argument,
    with_task_seconds,
)
from xrm_teleop.experiment.recording import TrialRecorder
from xrm_teleop.experiment.replay import frozen_predictions
from xrm_teleop.experiment.rerun_log import LiveTarget
from xrm_teleop.experiment.rig_builder import (
    RigRequest,
    SessionRig,
    TactorChoice,
    build_rig,
    choose_clock,
    choose_tactors,
    close_rig,
    is_simulated_subject,
    keep_simulated_profile,
)
from xrm_teleop.experiment.tuned_task import (
    make_tuned_policy,
    recorder_extension,
    tuned_metadata,
)
from xrm_teleop.paper import (
    ALL_TASKS,
    FEEDBACK_PREDICTIVE,
    FEEDBACK_REACTIVE,
    FEEDBACK_TUNED,
    PAPER_THRESHOLDS,
    REACH_TEST_TASKS,
    TASK_PREDICTIVE,
    TASK_REACH_TRAINING,
    TASK_TRAINING,
)
from xrm_teleop.predict.horde import horde_path
from xrm_teleop.predict.learner import Learner
from xrm_teleop.predict.policies import make_policy, preset_config
from xrm_teleop.predict.thresholds import (
    CalibratedThresholds,
    Thresholds,
    calibrate_thresholds,
    choose_thresholds,
)
from xrm_teleop.predict.tuning import TunedPolicy
from xrm_teleop.questionnaire import append_answers, not_asked
from xrm_teleop.sim.loop import (
    FastClock,
    RealTimeClock,
    TickResult,
    TrialControl,
    TrialOutcome,
    run_trial,
)
from xrm_teleop.subject import SimulatedSubject, shoulder_view
from xrm_teleop.trial_file import read_trial_file, trial_stem


@dataclass
class SessionOptions:
    subject: str
    input_spec: str = "keyboard"
    tactor_spec: str | None = None  # None: audio for a person in feedback tasks, else none
    protocol_path: str | None = None
    subjects_dir: Path = Path("subjects")
    seed: int = 0
    clock: str | None = None  # "realtime" | "fast" | None = decide from the devices
    non_interactive: bool = False
    task_seconds: float | None = None
    tasks: tuple[str, ...] = ()  # run only these task kinds (e.g. to resume)
    weights: Path | None = None  # start from these trained weights (e.g. to resume)
    view: bool = False
    rerun: bool = True
    quiet: bool = False
    profile: Path | None = None  # simulated subject's profile.toml (default: from the spec/ID)
    rig_path: Path | None = None  # device settings TOML ([gamepad] [di149] [sleeve] ...)
    order_index: int | None = None  # position in the counterbalancing (default: from the ID)
    live: LiveTarget | None = None  # also stream every trial to this running rerun viewer
    arm_spec: str = "sim"  # --arm: sim, or dxl:PORT (a real XRM on a Dynamixel bus)
    arm_baud: int | None = None  # --baud for --arm dxl (default: the rig file's [arm] baud)
    # a stop no signal brings (a Dask worker's): its signal number once stopped, else None;
    # asked before each task and every tick, it closes the session as that signal would
    stop_check: Callable[[], int | None] | None = None


@dataclass
class TrialRecord:
    task: str
    parquet: Path
    rrd: Path
    ticks: int  # ticks run
    complete: bool
    late_ticks: int
    faults: int = 0  # device faults that overlap the trial (its metadata's device_faults)
    disk_rows: int | None = None  # rows readable on disk at the end (None: no table there)
    disk_complete: bool = False  # the table on disk is the complete one

    def listing(self) -> str:
        """What is on disk, e.g. '01-training.parquet (6000 ticks)'; '' when nothing is."""
        if self.disk_rows is None:
            return ""
        state = "" if self.disk_complete else ", incomplete"
        flagged = f", {self.faults} device fault(s)" if self.faults else ""
        return f"{self.parquet.name} ({self.disk_rows} ticks{state}{flagged})"


@dataclass
class SessionResult:
    folder: Path
    trials: list[TrialRecord] = field(default_factory=list)
    interrupted: bool = False  # a stop signal, or the real arm stopped itself
    stop_signal: int = 0  # the stop signal (SIGINT, SIGTERM, SIGHUP) that ended it, if one did
    arm_fault: str = ""  # why the real arm stopped itself (torque off), if it did
    quit: bool = False  # the experimenter stopped the session (q) before its last task
    calibration: CalibratedThresholds | None = None
    planned: int = 0  # tasks the session was to run
    unwritten: list[Path] = field(default_factory=list)  # the disk refused them to the end
    disk_report: str = ""  # durable.DiskGuard.report(): what was and was not written
    error: str = ""  # the error that stopped the session, if one did
    discarded: bool = False  # quit at the first prompt: nothing recorded, no folder kept

    @property
    def complete(self) -> bool:
        done = len(self.trials) == self.planned and all(t.complete for t in self.trials)
        ok = not self.interrupted and not self.quit and not self.unwritten and not self.error
        return ok and done

    @property
    def faulty(self) -> bool:
        """A fault, not a choice, shaped the record: a device fault in a trial, the arm
        stopping itself, files the disk refused to the end, an error."""
        return bool(
            self.arm_fault or self.error or self.unwritten or any(t.faults for t in self.trials)
        )

    @property
    def exit_code(self) -> int:
        """README, "Exit codes": a stop signal's 128 + N; 1 for a fault; else 0 (complete, or
        stopped or aborted on purpose with q / a)."""
        if self.stop_signal:
            return stops.signal_exit(self.stop_signal)
        return stops.FAULT if self.faulty else stops.OK


def trial_metadata(
    protocol: Protocol,
    task: TaskSpec,
    index: int,
    subject: str,
    seed: int,
    thresholds: Thresholds,
    learner: Learner,
    simulated_subject: bool,
    versions: dict[str, str],
) -> dict[str, Any]:
    meta = dict(learner.metadata())
    calibration = thresholds.calibration.to_mapping() if thresholds.calibration else None
    meta.update(
        subject=subject,
        task=task.kind,
        task_index=index,
        protocol=protocol.name,
        period_s=protocol.arm.period_s,
        thresholds=dict(thresholds.values),
        threshold_source=thresholds.source,
        feedback=task.feedback,
        feedback_threshold=thresholds.of(task.feedback),
        calibration=calibration,
        seed=seed,
        versions=versions,
        simulated=simulated_subject,  # the subject, not the arm (that is "arm")
        learning_enabled=protocol.learning_in(task),
    )
    return meta


FAULT_KINDS = ("device_lost", "device_error")


class DeviceHealth:
    """Which devices are lost or failing now, over the whole session (event listener): a
    device lost in one task and not back is still lost when the next one starts."""

    def __init__(self) -> None:
        self.down: dict[str, Any] = {}  # device -> the event that took it down

    def __call__(self, event) -> None:
        device = event.data.get("device")
        if device is None:
            return
        if event.kind in FAULT_KINDS:
            self.down.setdefault(str(device), event)
        elif event.kind == "device_back":
            self.down.pop(str(device), None)

    def summary(self) -> str:
        return "; ".join(f"{device}: {e.message}" for device, e in self.down.items())


class DeviceFaults:
    """Writes every device failure of a trial into its metadata (``device_faults``), so the
    table says when a cue or the stick was not getting through, not only the event log:
    the failures during the trial, and (at tick 0) every device already down when it began."""

    KINDS = FAULT_KINDS

    def __init__(self, metadata: dict[str, Any], health: DeviceHealth | None = None) -> None:
        self.metadata = metadata
        self.metadata.setdefault("device_faults", [])
        for device, event in (health.down if health is not None else {}).items():
            self.metadata["device_faults"].append(
                {
                    "device": device,
                    "kind": event.kind,
                    "tick": 0,
                    "time_s": 0.0,
                    "message": f"already at the start of this task: {event.message}",
                    "carried": True,
                }
            )

    @property
    def count(self) -> int:
        return len(self.metadata["device_faults"])

    def __call__(self, event) -> None:
        if event.kind in self.KINDS and "device" in event.data:
            self.metadata["device_faults"].append(
                {
                    "device": str(event.data["device"]),
                    "kind": event.kind,
                    "tick": event.tick,
                    "time_s": round(event.time_s, 3),
                    "message": event.message,
                }
            )


class LiveWatch:
    """``--live``: says once (a warning event) when the live viewer stops answering
    mid-session (its window closed, the process died); the trials are recorded as before."""

    POLL_S = 1.0

    def __init__(self, live: LiveTarget, events: EventLog) -> None:
        self.live, self.events = live, events
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.POLL_S):
            if not self.live.answers():
                self.events.emit(
                    "warning",
                    f"live view: the rerun viewer at {self.live.url} stopped answering (closed "
                    "or crashed); nothing is shown live any more, every trial is still recorded "
                    "(review it with `xrm-teleop view`)",
                    url=self.live.url,
                )
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def saved_calibration(learner: Learner, path: Path) -> CalibratedThresholds | None:
    """The calibration saved with trained weights (None if they carry none)."""
    data = (learner.saved_metadata.get("extra") or {}).get("calibration")
    return CalibratedThresholds.from_mapping(data, f"{path}: calibration") if data else None


class Session:
    """Builds the rig once and runs the protocol's tasks through it."""

    def __init__(
        self, options: SessionOptions, protocol: Protocol | None = None, console=None
    ) -> None:
        self.options = options
        self.subject = check_subject_id(options.subject)
        if isinstance(options.seed, bool) or not isinstance(options.seed, int) or options.seed < 0:
            raise ConfigError(f"--seed {options.seed!r}: must be a whole number >= 0")
        self.protocol = with_task_seconds(
            protocol or load_protocol(options.protocol_path), options.task_seconds
        )
        self.protocol.validate()
        if options.order_index is not None and self.protocol.counterbalance == "none":
            raise ConfigError(  # it would be ignored: every subject gets the listed order
                "--order-index places the subject in the counterbalancing, and this protocol "
                'has none (counterbalance = "none"): drop it, or set counterbalance'
            )
        # the input's kind and target, checked before anything opens
        self.input_device = DeviceSpec.parse(options.input_spec, "--input")
        input_scheme(self.input_device)
        self.simulated_subject = is_simulated_subject(self.input_device)
        self.console = console
        from xrm_teleop.devices.rig import load_rig

        self.rig_configs = load_rig(options.rig_path)
        self.events = EventLog()
        # every file this session writes goes through it: a full disk never ends the session
        self.guard = DiskGuard(self.events)
        self.control = TrialControl()
        self.seeds = np.random.SeedSequence(options.seed)
        self._said: set[str] = set()  # one-time warnings already given
        self.tactors: TactorChoice | None = None  # --tactors as run (chosen in run())
        self.rig: SessionRig | None = None  # while the session runs (the console shows it)
        self.health = DeviceHealth()
        self.events.subscribe(self.health)
        self._trial_faults: dict[Path, int] = {}  # parquet -> device faults in its metadata
        self._recorder: TrialRecorder | None = None  # the trial file being (last) recorded
        self.reach = None  # a ReachRun when the protocol has reach tasks
        self._weights_extra: dict[str, Any] = {}  # weights.npz's metadata, kept for re-saves
        if self.protocol.has_reach:
            from xrm_teleop.experiment.reach_run import ReachRun

            self.reach = ReachRun(self.protocol, self.events)

    # -- before anything runs --
    def _check_destination(self) -> Path:
        """The subject's folder (not created yet): the data folder writable, the ID unique."""
        subjects_dir = Path(self.options.subjects_dir)
        check_writable(subjects_dir, create=False)  # made once every device has opened
        check_subject_case(subjects_dir, self.subject)
        return subjects_dir / self.subject

    def _prepare_subject(self, subject_dir: Path) -> None:
        """The subject's folder and profile, written only once every device has opened."""
        subject_dir.mkdir(parents=True, exist_ok=True)
        if self.simulated_subject:
            o = self.options
            target, subjects_dir = self.input_device.target, Path(o.subjects_dir)
            path = simulated_profile_path(target, o.profile, subjects_dir, subject_dir)
            keep_simulated_profile(path, subject_dir)
        else:
            write_human_profile(subject_dir, self.subject)

    def _task_order(self, check: bool = True) -> list[TaskSpec]:
        """The tasks this session runs; ``check`` refuses a predictive task without weights."""
        opts = self.options
        order = self.protocol.task_order(self.subject, opts.order_index)
        if opts.tasks:
            unknown = set(opts.tasks) - {t.kind for t in order}
            if unknown:
                raise ConfigError(
                    f"--tasks: {', '.join(sorted(unknown))} not in the protocol "
                    f"(its tasks: {', '.join(t.kind for t in order)})"
                )
            order = [t for t in order if t.kind in opts.tasks]
        kinds = [t.kind for t in order]
        if (
            check
            and TASK_PREDICTIVE in kinds
            and TASK_TRAINING not in kinds[: kinds.index(TASK_PREDICTIVE)]
            and not opts.weights
        ):
            raise ConfigError(
                "--tasks: predictive feedback needs trained weights: run the training task "
                "first or pass --weights <session>/weights.npz"
            )
        return order

    def _task_seed(self, task: TaskSpec, stage: str) -> int:
        """A seed per (session seed, task, stage): a task re-simulates alone, resumed or not."""
        words = [self.options.seed, ALL_TASKS.index(task.kind), sum(map(ord, stage))]
        return int(np.random.SeedSequence(words).generate_state(1)[0])

    def _rig_request(self, subject_dir: Path, tactors: TactorChoice, order) -> RigRequest:
        o = self.options
        return RigRequest(
            subject=self.subject,
            input_spec=o.input_spec,
            tactor_spec=tactors.spec,
            tactors_default=tactors.default,
            order=tuple(order),
            subjects_dir=Path(o.subjects_dir),
            subject_dir=subject_dir,
            seed=o.seed,
            weights=o.weights,
            view=o.view,
            profile=o.profile,
            rig_path=o.rig_path,
            arm_spec=o.arm_spec,
            arm_baud=o.arm_baud,
        )

    # -- the session --
    def run(self) -> SessionResult:
        subject_dir = self._check_destination()
        order = self._task_order()
        versions = software_versions()
        o = self.options
        tactors = choose_tactors(o.tactor_spec, o.input_spec, order)
        clock = choose_clock(o.clock, o.input_spec, tactors.spec, o.arm_spec)
        request = self._rig_request(subject_dir, tactors, order)
        rig = build_rig(request, self.protocol, self.events, self.rig_configs, self.seeds)
        self.tactors, self.rig = tactors, rig
        event_file: EventFile | None = None
        new_subject = not subject_dir.exists()
        watch: LiveWatch | None = None
        try:
            self._prepare_subject(subject_dir)
            folder = new_session_dir(subject_dir)
            result = SessionResult(folder, planned=len(order))
            event_file = EventFile(folder / "events.jsonl", self.guard)
            for early in self.events.events:  # what the devices said while opening
                event_file(early)
            self.events.subscribe(event_file)
            self._write_session_toml(folder, order, versions, clock)
            if self.options.weights:
                result.calibration = saved_calibration(rig.learner, self.options.weights)
                self._weights_extra = dict(rig.learner.saved_metadata.get("extra") or {})
                if self.reach is not None:
                    self.reach.load_state(Path(self.options.weights))
            if self.options.live is not None:
                watch = LiveWatch(self.options.live, self.events)
            self._run_tasks(rig, order, result, clock, versions, event_file)
        finally:
            if watch is not None:
                watch.close()
            close_rig(rig)
            if event_file is not None:
                self.events.unsubscribe(event_file)
                event_file.close()
        self._settle_writes(result)
        if result.quit and not result.trials and not result.unwritten:
            self._discard(result, subject_dir, new_subject)
            return result
        if not result.complete:
            hint = self.resume_hint(result)
            # after a hang-up there is no terminal: the session folder says it too
            self.guard.write_file(result.folder / RESUME_FILE, (hint + "\n").encode())
            if not self.options.quiet:
                stops.say(hint)
        elif result.disk_report and not self.options.quiet:  # complete, but say what the disk did
            stops.say(f"Disk errors during the session:\n{result.disk_report}")
        if result.error:
            raise DataError(result.error)
        return result

    def _discard(self, result: SessionResult, subject_dir: Path, new_subject: bool) -> None:
        """q at the first prompt: no trial was recorded, so no session folder is left behind
        (nor the subject's, if this session made it)."""
        made_here = {"events.jsonl", "session.toml"}
        if {p.name for p in result.folder.iterdir()} <= made_here:
            shutil.rmtree(result.folder)
            result.discarded = True
            with contextlib.suppress(OSError):  # only if no other session is in it
                result.folder.parent.rmdir()
            if new_subject:
                (subject_dir / "profile.toml").unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    subject_dir.rmdir()
        if not self.options.quiet:
            stops.say("Nothing was recorded; no session folder was kept.")

    def _settle_writes(self, result: SessionResult) -> None:
        """A last retry of whatever the disk refused; then the record of what is missing and
        of what each trial has on disk."""
        self.guard.retry_all()
        # the .rrd is the review copy: reported, but the record is the tables and weights
        result.unwritten = [p for p in self.guard.pending if p.suffix != ".rrd"]
        result.disk_report = self.guard.report()
        for trial in result.trials:
            trial.disk_rows, trial.disk_complete = rows_on_disk(trial.parquet)

    def _run_tasks(
        self,
        rig: SessionRig,
        order: list[TaskSpec],
        result: SessionResult,
        clock,
        versions: dict[str, str],
        event_file: EventFile,
    ) -> None:
        """Every task in order; a stop or a fault keeps what was recorded and marks the result."""
        inflight: tuple[TaskSpec, Path] | None = None
        try:
            for index, task in enumerate(order, start=1):
                self._check_stop()
                self._check_space(result.folder)
                thresholds = self._thresholds(result.calibration)
                inflight = (task, trial_stem(result.folder, index, task.kind))
                rig.arm.begin_task(self._task_seed(task, "servo"))
                record = self._run_task(
                    rig, result.folder, index, task, thresholds, clock, versions, event_file
                )
                inflight = None
                if record is None:  # quit at the start prompt: nothing recorded
                    result.quit = True
                    break
                result.trials.append(record)
                if self.reach is not None and task.is_reach:
                    self._save_reach_learners(result.folder, rig.learner)
                if task.kind == TASK_TRAINING and self.protocol.learning_in(task):
                    recorder = self._recorder
                    assert recorder is not None  # _run_task opened it for this trial
                    # saved before anything waits on a person (the questionnaire)
                    result.calibration = (
                        self._after_training(result.folder, record, rig.learner, recorder)
                        or result.calibration
                    )
                self._ask_workload(result.folder, task)
                self.guard.retry_all()  # space may be back: weights, tables, events
                if self.control.quit_after_task:
                    result.quit = index < len(order)
                    break
        except (ArmFault, XrmError, KeyboardInterrupt) as exc:
            if inflight is not None:
                self._keep_interrupted_trial(rig, result, *inflight)
            self._keep_trained_weights(rig, result)
            if isinstance(exc, XrmError) and not isinstance(exc, ArmFault):
                # e.g. the predictions went NaN: the session stops with that error
                result.error = str(exc)
                self.events.emit("error", f"session stopped: {exc}")
            elif isinstance(exc, ArmFault):  # (--arm dxl) the real arm stopped itself
                result.interrupted = True
                result.arm_fault = str(exc)
                self.events.emit("interrupted", f"session stopped: {exc}")
            else:  # Ctrl-C, SIGTERM, SIGHUP: the registry has switched the devices off
                result.interrupted = True
                result.stop_signal = stops.stop_signal_of(exc)
                self.events.emit(
                    "interrupted",
                    f"session stopped by {stops.signal_name(result.stop_signal)}; "
                    "recorded ticks kept",
                    signal=stops.signal_name(result.stop_signal),
                )

    def _check_stop(self) -> None:
        check = self.options.stop_check
        signum = check() if check is not None else None
        if signum:
            raise stops.Stopped(signum)

    def _check_space(self, folder: Path) -> None:
        """Before each task: a disk that filled up mid-session is reported, not fatal (the
        session was checked at its start; what cannot be written waits in memory)."""
        try:
            check_writable(folder)
        except DataError as exc:
            if "low-space" not in self._said:
                self._said.add("low-space")
                self.events.emit(
                    "warning",
                    f"{exc}; the session goes on, keeping in memory whatever cannot be written",
                )

    def _save_weights(self, folder: Path, learner: Learner, **metadata: Any) -> None:
        """weights.npz through the disk guard (atomic; kept in memory while the disk is full).
        With reach tasks the reach learners go into the same file (``reach_*`` arrays and
        ``extra.reach``), so ``--weights`` resumes them too."""
        path = folder / "weights.npz"
        if not np.isfinite(learner.weights_per_joint).all():
            self.events.emit("warning", f"{path.name} not saved: the weights are not finite")
            return
        metadata.pop("reach", None)
        self._weights_extra = dict(metadata)
        arrays = None
        if self.reach is not None:
            arrays = self.reach.state_arrays()
            metadata["reach"] = self.reach.state_metadata()
        self.guard.write_file(path, learner.npz_bytes(path, arrays, **metadata))
        if learner.horde is not None:  # the tuned task's GVFs at other gammas, beside it
            self.guard.write_file(horde_path(path), learner.horde.npz_bytes())

    def _save_reach_learners(self, folder: Path, learner: Learner) -> None:
        """After a reach task: weights.npz again, with what the reach learners know now."""
        extra = dict(self._weights_extra)
        extra.setdefault("subject", self.subject)
        extra.setdefault("session", folder.name)
        self._save_weights(folder, learner, **extra)

    def _keep_interrupted_trial(
        self, rig: SessionRig, result: SessionResult, task: TaskSpec, stem: Path
    ) -> None:
        parquet = stem.with_suffix(".parquet")
        recorder = self._recorder
        if recorder is None or recorder.parquet_path != parquet:
            return  # stopped at the task's start prompt: nothing of it was recorded
        # interrupted before its trial ran, or inside its final write: finish it, so the
        # table is plain Parquet rather than a header and a journal
        if not recorder.closed:
            recorder.close(False)
        elif not recorder.written:
            self.guard.attempt(recorder)
        if any(t.parquet == parquet for t in result.trials):
            return
        faults = self._trial_faults.get(parquet, 0)
        result.trials.append(
            TrialRecord(
                task.kind, parquet, stem.with_suffix(".rrd"), len(recorder), False, 0, faults
            )
        )
        if task.kind == TASK_TRAINING:
            self._save_weights(
                result.folder,
                rig.learner,
                subject=self.subject,
                session=result.folder.name,
                trained_on=parquet.name,
                complete=False,
            )

    def _keep_trained_weights(self, rig: SessionRig, result: SessionResult) -> None:
        """Stopped after training ended but before its weights were saved: save them now."""
        path = result.folder / "weights.npz"
        trained = [t for t in result.trials if t.task == TASK_TRAINING]
        if not trained or path.exists() or path in self.guard.pending:
            return
        self._save_weights(
            result.folder,
            rig.learner,
            subject=self.subject,
            session=result.folder.name,
            trained_on=trained[-1].parquet.name,
            complete=trained[-1].complete,
        )

    def _after_training(
        self, folder: Path, record: TrialRecord, learner: Learner, recorder: TrialRecorder
    ) -> CalibratedThresholds | None:
        """Calibrate from the training trial (always; applied if "auto") and save the weights.
        ``recorder`` is the trial's: its rows are in memory whatever the disk did."""
        cal = self._calibrate(recorder.columns(), learner)
        mapping = cal.to_mapping() if cal is not None else None
        # the calibration travels with the weights, so a resumed session (--weights) applies it too
        self._save_weights(
            folder,
            learner,
            subject=self.subject,
            session=folder.name,
            trained_on=record.parquet.name,
            complete=record.complete,
            calibration=mapping,
        )
        if cal is not None:
            applied = self.protocol.thresholds == "auto"
            self.events.emit(
                "calibration",
                f"noise-calibrated thresholds: reactive {cal.reactive:.0f} "
                f"(paper {PAPER_THRESHOLDS[FEEDBACK_REACTIVE]:g}), predictive "
                f"{cal.predictive:.0f} (paper {PAPER_THRESHOLDS[FEEDBACK_PREDICTIVE]:g}); "
                f"{'applied' if applied else 'not applied (protocol uses the paper values)'}",
                applied=applied,
                **(mapping or {}),
            )
        return cal

    def _thresholds(self, calibration: CalibratedThresholds | None) -> Thresholds:
        """The thresholds in force; a task's own ``threshold`` wins over any calibration."""
        tasks = self.protocol.tasks
        fixed = {t.feedback: self.protocol.fixed_threshold(t) for t in tasks}
        explicit = {t.feedback for t in tasks if t.threshold is not None}
        return choose_thresholds(fixed, explicit, calibration, self.protocol.thresholds == "auto")

    def _policy(self, task: TaskSpec, thresholds: Thresholds):
        if task.feedback == FEEDBACK_TUNED:
            seed = self._task_seed(task, "tuning")
            return make_tuned_policy(task, self.protocol, thresholds, self.events, seed)
        cfg = preset_config(
            task.feedback,
            thresholds.of(task.feedback),
            tactor_rules=self.protocol.tactor_rules.get(task.feedback, {}),
            switch_cue=self.protocol.switch_cue,
            period_s=self.protocol.arm.period_s,
        )
        return make_policy(cfg, self.events)

    def _run_task(
        self,
        rig: SessionRig,
        folder: Path,
        index: int,
        task: TaskSpec,
        thresholds: Thresholds,
        clock: FastClock | RealTimeClock,
        versions: dict[str, str],
        event_file: EventFile,
    ) -> TrialRecord | None:
        """One task: set the stages up, wait for the experimenter, record the trial.
        None when the experimenter quit at the start prompt (nothing is recorded)."""
        stem = trial_stem(folder, index, task.kind)
        self._prepare_stages(rig, task, thresholds)
        threshold = thresholds.of(task.feedback)
        n_ticks = int(round(task.duration_s / self.protocol.arm.period_s))
        if self.console is not None:
            self.console.begin_task(self, task, index, threshold, n_ticks, thresholds=thresholds)
        self._warn_if_devices_down(index, task)
        if self.console is not None and not self.options.non_interactive:
            try:
                start = self.console.wait_for_start(task)
            except BaseException:  # a stop at the prompt: the console lets go of the terminal
                self.console.cancel_task(task)
                raise
            if not start:
                self.console.cancel_task(task)
                self.events.emit("quit", f"experimenter quit before task {index} {task.kind}")
                return None
        meta = self._task_metadata(rig, index, task, thresholds, versions)
        faults = DeviceFaults(meta, self.health)  # devices already down go in at tick 0
        meta.update(tuned_metadata(rig.policy, task, self.protocol, thresholds))
        recorder = self._open_recorder(stem, meta, task, threshold, rig.policy)
        rig.recorder = self._recorder = recorder
        self._trial_faults[stem.with_suffix(".parquet")] = faults.count
        event_file.task = task.kind
        self.events.tick, self.events.time_s = 0, 0.0
        self.events.emit(
            "task_start",
            f"task {index} {task.kind} starts ({task.duration_s:g} s)",
            task=task.kind,
            index=index,
            thresholds=dict(thresholds.values),
        )
        if self.reach is not None:
            self.reach.start(rig)
        outcome = self._run_trial(rig, recorder, task, n_ticks, clock)
        return TrialRecord(
            task.kind,
            stem.with_suffix(".parquet"),
            stem.with_suffix(".rrd"),
            outcome.ticks,
            outcome.complete,
            outcome.late_ticks,
            self._trial_faults[stem.with_suffix(".parquet")],
        )

    def _warn_if_devices_down(self, index: int, task: TaskSpec) -> None:
        """Before a task's start prompt: a device still lost or failing is said out loud."""
        if self.health.down:
            self.events.emit(
                "warning",
                f"task {index} {task.kind} is about to start while {self.health.summary()}; "
                "fix it before starting, or the trial is flagged (device_faults)",
                devices=sorted(self.health.down),
            )

    def _prepare_stages(self, rig: SessionRig, task: TaskSpec, thresholds: Thresholds) -> None:
        rig.reset_pose()
        rig.learner.start_task(self.protocol.learning_in(task))
        rig.policy = self._policy(task, thresholds)
        arm_view = shoulder_view(rig.arm) if task.sees_arm else None
        if self.reach is not None:
            self.reach.begin_task(rig, task)
            if task.is_reach:
                arm_view = self.reach.view(rig) if task.sees_arm else None
        text = task.instruction_text(self.protocol.reach.hold_s)
        rig.input.begin_task(task.kind, text, arm_view)
        if task.feedback == FEEDBACK_PREDICTIVE:
            self._warn_if_always_on(thresholds)

    def _task_metadata(
        self,
        rig: SessionRig,
        index: int,
        task: TaskSpec,
        thresholds: Thresholds,
        versions: dict[str, str],
    ) -> dict[str, Any]:
        meta = trial_metadata(
            self.protocol,
            task,
            index,
            self.subject,
            self.options.seed,
            thresholds,
            rig.learner,
            self.simulated_subject,
            versions,
        )
        meta["controller_deadzone"] = rig.controller.config.deadzone
        if self.reach is not None and task.is_reach:
            meta["reach"] = self.reach.metadata(task)
        if isinstance(rig.input, SimulatedSubject):  # its tuned-feedback preference (analysis)
            meta["preferred_lead_s"] = rig.input.params.preferred_lead_s
        meta["input"] = self.options.input_spec
        meta["arm"] = self.options.arm_spec  # --arm
        return meta

    def _open_recorder(
        self,
        stem: Path,
        meta: dict[str, Any],
        task: TaskSpec,
        threshold: float | None,
        policy=None,
    ) -> TrialRecorder:
        return TrialRecorder(
            stem,
            meta,
            events=self.events,
            rerun=self.options.rerun,
            thresholds={task.feedback: threshold} if threshold is not None else None,
            live=self.options.live,
            min_free_bytes=None,  # checked before the task (_check_space); a full disk waits
            guard=self.guard,
            **recorder_extension(policy),
        )

    def _run_trial(
        self,
        rig: SessionRig,
        recorder: TrialRecorder,
        task: TaskSpec,
        n_ticks: int,
        clock: FastClock | RealTimeClock,
    ) -> TrialOutcome:
        """The trial itself; device faults go into its metadata, the console ends cleanly.
        Its first tick is checked against the stage contract (``FirstTickCheck``)."""
        self.control.abort, self.control.reason = False, ""
        reach = self.reach
        hooks: list[Callable[[int, TickResult], None]] = [FirstTickCheck(f"task {task.kind}")]
        if reach is not None:
            hooks.append(reach.after_tick)
        if self.console is not None:
            hooks.append(self.console.on_tick)

        def on_tick(k: int, result: TickResult) -> None:
            for hook in hooks:
                hook(k, result)

        faults = DeviceFaults(recorder.metadata)  # the carried ones are in already
        parquet = recorder.parquet_path
        self.events.subscribe(faults)
        console_poll = self.control.poll
        if self.options.stop_check is not None:

            def poll() -> None:
                self._check_stop()
                if console_poll is not None:
                    console_poll()

            self.control.poll = poll
        try:
            return run_trial(rig, n_ticks, clock, self.control, on_tick)
        finally:
            self.control.poll = console_poll
            if reach is not None:
                reach.end_task()
            self.events.unsubscribe(faults)
            self._trial_faults[parquet] = faults.count
            if isinstance(rig.policy, TunedPolicy):  # it stops listening for signals
                rig.policy.close()
            if self.console is not None:
                self.console.end_task(task, len(recorder), n_ticks)

    def _warn_if_always_on(self, thresholds: Thresholds) -> None:
        """Say so before the task when a fixed predictive threshold sits under most free-space
        predictions of this subject's training: the cue would buzz nearly all the time."""
        cal, threshold = thresholds.calibration, thresholds.of(FEEDBACK_PREDICTIVE)
        if cal is None or threshold is None:
            return
        if thresholds.source == "auto" and threshold == cal.predictive:
            return  # the calibrated value itself
        median = cal.prediction.median
        if median is not None and threshold < median:
            self.events.emit(
                "warning",
                f"the predictive threshold {threshold:.0f} lies below the median free-space "
                f"prediction ({median:.0f}) of this subject's training: the shoulder tactor will "
                f"be on most of the time away from the walls; the calibrated threshold is "
                f'{cal.predictive:.0f} (protocol thresholds = "auto")',
                threshold=threshold,
                median_free_space_prediction=median,
                calibrated=cal.predictive,
            )

    def _calibrate(
        self, columns: dict[str, np.ndarray], learner: Learner
    ) -> CalibratedThresholds | None:
        """Noise-calibrated thresholds from the training trial; None if it is too short."""
        if len(columns["tick"]) < 2:
            return None
        # the predictive task sees the frozen final weights, not the ones still learning
        frozen = frozen_predictions(columns, learner)
        try:
            return calibrate_thresholds(
                columns,
                self.protocol.calibration,
                prediction=frozen,
                gamma=learner.config.gamma,
                prediction_scale=learner.config.prediction_scale,
            )
        except DataError as exc:
            fallback = (
                " the paper's thresholds are used" if self.protocol.thresholds == "auto" else ""
            )
            self.events.emit(
                "warning", f"threshold calibration skipped: {exc};{fallback}".rstrip(";")
            )
            return None

    def _write_session_toml(self, folder: Path, order: list[TaskSpec], versions, clock) -> None:
        self._session_record = {
            "subject": self.subject,
            "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "seed": self.options.seed,
            "input": self.options.input_spec,
            **self._tactor_record(),
            "arm": self.options.arm_spec,
            "clock": "realtime" if clock.realtime else "fast",
            "simulated": self.simulated_subject,
            "task_order": [t.kind for t in order],
            "versions": versions,
            "urdf_sha256": urdf_digests(self.protocol.arm.urdf_path),
            "protocol": to_mapping(self.protocol),
            "rig": to_mapping(self.rig_configs),
            "workload": {},
        }
        write_session_toml(folder, self._session_record, self.guard)

    def _tactor_record(self) -> dict[str, Any]:
        """session.toml's word on the tactors: the spec run, who chose it, what is live."""
        from xrm_teleop.devices.tactors import describe_renderers

        choice = self.tactors or TactorChoice(self.options.tactor_spec or "none", False)
        live = describe_renderers(self.rig.tactors) if self.rig is not None else []
        return {
            "tactors": choice.spec,
            "tactors_chosen": f"default: {choice.reason}" if choice.default else "--tactors",
            "tactors_live": live,  # what the subject feels or hears; [] = nothing
        }

    def _ask_workload(self, folder: Path, task: TaskSpec) -> None:
        """The protocol's questionnaire after a task; a subject not asked is recorded missing."""
        kind = self.protocol.questionnaire.kind
        if kind == "none":
            return
        if self.simulated_subject:
            answers = not_asked(self.subject, task.kind, kind, "simulated subject")
        elif self.options.non_interactive or self.console is None:
            answers = not_asked(self.subject, task.kind, kind, "non-interactive")
        else:
            try:
                answers = self.console.ask_workload(self.subject, task, kind)
            except KeyboardInterrupt as stop:  # a stop mid-questionnaire: keep what was typed
                partial = getattr(stop, "answers", None)
                if partial is not None:
                    self._keep_answers(folder, task, kind, partial)
                raise
        self._keep_answers(folder, task, kind, answers)

    def _keep_answers(self, folder: Path, task: TaskSpec, kind: str, answers) -> None:
        """One task's answers into workload.csv and session.toml."""
        try:
            append_answers(folder, answers)
        except OSError as exc:  # the answers are in session.toml too (through the guard)
            csv_path = folder / "workload.csv"
            self.guard.failure(csv_path, exc, "the answers are kept in session.toml")
            self.guard.give_up(csv_path, "this task's answers are missing here (see session.toml)")
        self._session_record["workload"][task.kind] = {
            "questionnaire": kind,
            "answered": answers.answered,
            "utc": answers.utc,
            "index": answers.index,
            "scores": dict(answers.scores),
        }
        write_session_toml(folder, self._session_record, self.guard)
        self.events.emit(
            "workload",
            f"{kind} after {task.kind}: {answers.answered}",
            task=task.kind,
            index=answers.index,
        )

    def resume_hint(self, result: SessionResult) -> str:
        """What is on disk, what the disk refused, and the one line that resumes the session."""
        kept = ", ".join(filter(None, (t.listing() for t in result.trials))) or "nothing yet"
        hint = f"Kept in {result.folder}: {kept}."
        if result.disk_report:
            hint += "\n" + result.disk_report
        todo = self.remaining_tasks(result)
        if todo:
            if result.unwritten:
                hint += "\nFree some disk space first: the disk refused the files above."
            hint += "\nTo resume, run:\n  " + self.resume_command(result, todo)
        return hint

    def remaining_tasks(self, result: SessionResult) -> list[str]:
        """The task kinds still to run, in order, such that the resume line always runs: a
        predictive task without trained weights on disk brings training back in."""
        unwritten = set(result.unwritten)
        # done: complete, and that complete table is on disk (rows_on_disk at the end)
        done = {t.task for t in result.trials if t.complete and t.disk_complete}
        from xrm_teleop.experiment.reach_run import reach_warmed_up

        weights = result.folder / "weights.npz"
        if TASK_TRAINING in done and (weights in unwritten or not weights.exists()):
            done.discard(TASK_TRAINING)  # its weights never reached the disk: train again
        saved = None if weights in unwritten else weights
        if TASK_REACH_TRAINING in done and not reach_warmed_up(saved):
            done.discard(TASK_REACH_TRAINING)  # what it learned never reached the disk
        order = [t.kind for t in self._task_order(check=False)]
        todo = [kind for kind in order if kind not in done]
        has_weights = weights.exists() or bool(self.options.weights)
        if TASK_PREDICTIVE in todo and TASK_TRAINING not in todo and not has_weights:
            todo = [kind for kind in order if kind in {*todo, TASK_TRAINING}]
        reach_tests = set(REACH_TEST_TASKS) & set(todo)
        if reach_tests and TASK_REACH_TRAINING in order and TASK_REACH_TRAINING not in todo:
            given = Path(self.options.weights) if self.options.weights else None
            if not (reach_warmed_up(saved) or reach_warmed_up(given)):
                todo = [kind for kind in order if kind in {*todo, TASK_REACH_TRAINING}]
        return todo

    def resume_command(self, result: SessionResult, todo: list[str]) -> str:
        """One shell line that runs the remaining tasks with every option this session had."""
        o = self.options
        args = [
            "session",
            "--subject",
            self.subject,
            "--input",
            o.input_spec,
            "--tasks",
            ",".join(todo),
            "--subjects-dir",
            str(Path(o.subjects_dir).resolve()),
            "--seed",
            str(o.seed),
        ]
        # as run, so a default that worked is kept (a default of none is the default again)
        chosen = self.tactors
        tactors = chosen.spec if chosen is not None else o.tactor_spec
        default_none = chosen is not None and chosen.default and tactors == "none"
        if tactors is not None and not default_none:
            args += ["--tactors", tactors]
        if o.protocol_path:
            args += ["--protocol", protocol_argument(o.protocol_path)]
        if o.rig_path:
            args += ["--rig", str(Path(o.rig_path).resolve())]
        if o.clock:
            args += ["--clock", o.clock]
        if o.order_index is not None:
            args += ["--order-index", str(o.order_index)]
        if o.task_seconds is not None:
            args += ["--task-seconds", f"{o.task_seconds:g}"]
        if o.arm_spec != "sim":  # --arm
            args += ["--arm", o.arm_spec] + (["--baud", str(o.arm_baud)] if o.arm_baud else [])
        weights = result.folder / "weights.npz"
        trained = weights if weights.exists() else o.weights
        if TASK_TRAINING not in todo and trained:
            args += ["--weights", str(Path(trained).resolve())]
        if o.live is not None:  # --live [native|web]
            args += ["--live"] + ([o.live.mode] if o.live.mode != "auto" else [])
        args += [
            flag
            for flag, on in (
                ("--non-interactive", o.non_interactive),
                ("--no-rerun", not o.rerun),
                ("--view", o.view),
            )
            if on
        ]
        return shlex.join([*command_prefix(), *args])


RESUME_FILE = "resume.txt"


def rows_on_disk(parquet: Path) -> tuple[int | None, bool]:
    """(rows readable on disk, whether the table there is the complete one); (None, False)
    when there is no readable table."""
    try:
        trial = read_trial_file(parquet, ["tick"])
    except DataError:
        return None, False
    return len(trial.columns["tick"]), trial.metadata.get("complete") is True


def command_prefix() -> list[str]:
    """How to run xrm-teleop again from this shell: the script if it is on PATH, else -m."""
    script = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    if script is not None and script.name == "xrm-teleop":
        found = shutil.which("xrm-teleop")
        if found and Path(found).resolve() == script.resolve():
            return ["xrm-teleop"]
        if script.exists():
            return [str(script.resolve())]
    return [sys.executable, "-m", "xrm_teleop"]


def run_session(
    options: SessionOptions, protocol: Protocol | None = None, console=None
) -> SessionResult:
    return Session(options, protocol, console).run()
