"""One trial's rerun ``.rrd``: the arm and box in 3D beside the signals, laid out for review.

Nothing in the .rrd depends on the wall clock (log_time/log_tick and the start-time property
are off), so two runs of the same trial compare equal with ``rerun rrd compare --unordered``.

A trial can also be streamed live to a running viewer (``LiveTarget``, ``session --live``).
The live stream is a second recording stream with the same application and recording id,
sending to the viewer's gRPC server only, rather than a second sink on the file's stream:

- the .rrd is the same with or without ``--live`` (same 5 s batches, same chunks, every tick),
  while the live view gets a lighter stream (``LiveTarget``: every 4th tick, a batch every 2 s)
  that a viewer rendering in software keeps up with; the sender thread measures how far behind
  the viewer is and the console hears of it (``_say_lag``);
- the file's ``flush`` (crash safety, every few seconds) never waits on the network: a
  stream that tees to a gRPC sink flushes both, and a viewer that went away stalls it;
- the tick thread only copies the new rows; a thread of the live stream's own builds the
  rerun columns (a few ms per batch, 13 ``send_columns``, mostly per-call cost) while the loop
  sleeps, and the SDK queues them (measured: 400 sends to an unreachable viewer in 74 ms).
  Only closing a stream whose viewer vanished mid-trial waits (5 s, the SDK's last
  connection attempt), which ``close`` moves off the calling thread.

rerun entity tree (stage names, as in the loop)::

    /xrm/..., /workspace/...   the arm and box URDFs (static)
    /tf_roots/<robot>          static: each URDF root link attached to the scene root
    /arm/joints/<joint>        animated joint transforms (from Present Position)
    /arm/contact               ground-truth wall contact, 0/1
    /input/stick               stick x, y
    /controller/active_joint   index into JOINTS
    /servos/position           raw Present Position per joint
    /servos/load_signed        Present Load decoded: magnitude, CCW positive, CW negative
                               (the raw register, bit 10 = CW, stays in the trial table)
    /learner/prediction, /learner/cumulant, /thresholds/<name>
    /tactors/intensity         one series per tactor
    /tuning/forecast, /tuning/threshold, /tuning/gamma, /tuning/signal   a tuned trial only:
                               the tuned cue's forecast and threshold (load units), its GVF's
                               gamma, and the user's signals (1 too early ... 4 disapprove)
    /reach/target, /reach/fingertip   a reach task's target on show (from its target_shown
                               events) and the fingertip pad (forward kinematics of Present
                               Position), in the 3D view
    /reach/distance_cm         the fingertip's distance from the target on show, and its
                               tolerance (the targets replayed from the metadata's list)
    /reach/speed_percent       shared control's speed factor: command_velocity over what the
                               stick alone asked for, % (100 outside reach_shared)
    /events                    TextLog of every EventLog event (feedback signals included)
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import socket
import subprocess
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import numpy as np

from xrm_teleop.assets import URDF_DIR
from xrm_teleop.errors import DataError
from xrm_teleop.events import WARNING_KINDS, Event
from xrm_teleop.paper import FEEDBACK_TUNED
from xrm_teleop.signals import JOINTS, TACTORS
from xrm_teleop.sim.servo import RAD_PER_UNIT, is_cw, magnitude
from xrm_teleop.trial_table import ColumnBuffer, json_default

if TYPE_CHECKING:
    from xrm_teleop.reach.targets import TargetTracker

APPLICATION_ID = "xrm_teleop"
# rerun's flush() waits forever by default, also for a file writer that has died (ENOSPC);
# with a timeout it raises instead, and the recorder carries on without the .rrd.
FLUSH_TIMEOUT_S = 10.0
LIVE_FLUSH_TIMEOUT_S = 5.0  # a live batch not at the viewer's server by then: it is behind
VIEWER_POLL_S = 5.0  # how often a native viewer is asked what it holds
# The console hears of it when the live view is this much later than its batching makes it,
# and again once it is back within LIVE_CAUGHT_UP_S.
LIVE_LAG_WARN_S = 5.0
LIVE_CAUGHT_UP_S = 1.0
# Where the review's 3D view looks from and at (m, URDF frame, z up): above and to the right
# of the subject, as the PyBullet window (sim/gui_view.py), so the arm, all four walls and the
# floor are in the picture.
EYE_POSITION = (0.05, -0.36, 0.62)
EYE_TARGET = (0.16, 0.0, 0.22)


def active_threshold_names(thresholds: dict[str, float], policy: str) -> set[str]:
    """The threshold the trial's feedback policy compares against (none on a no-feedback trial).

    ``policy`` is the task's feedback policy ("training", "none", "reactive", "predictive"):
    only a threshold of that name switches tactors on this trial; the others are reference
    lines.
    """
    return {policy} & set(thresholds)


def recording_id(parquet_path: Path) -> str:
    """Deterministic and unique per trial: the last folders (subject/sessions/<ts>) + the stem.

    The viewer merges recordings with equal ids, so a bare stem ("03-predictive") would mix
    sessions when a whole subject folder is opened.
    """
    path = parquet_path.resolve().with_suffix("")
    return "/".join(path.relative_to(path.anchor).parts[-4:])


def signed_load(raw: np.ndarray) -> np.ndarray:
    """Present Load register (bits 0-9 magnitude, bit 10 = CW) -> signed units, CCW positive.

    Plotting the register itself makes a load that changes direction jump between ~0 and
    1,024-2,047, which reads as noise.
    """
    raw = np.asarray(raw, dtype=np.int64)
    mag = magnitude(raw).astype(np.float64)
    return np.where(is_cw(raw), -mag, mag)


@dataclass(frozen=True)
class LiveTarget:
    """A running viewer to stream trials to while they are recorded (picklable, for studies).

    ``url`` is the viewer's gRPC endpoint (``rerun+http://127.0.0.1:PORT/proxy``). The live view
    is kept light enough for a viewer rendering in software (a browser on a machine without a
    GPU fell behind without bound at 20 Hz every 0.25 s): rows go out every ``every_s`` seconds
    of wall time, every ``keep_every``-th tick of them (5 Hz); the .rrd keeps every tick.
    """

    url: str
    every_s: float = 2.0
    keep_every: int = 4
    mode: str = "auto"  # as --live was given (auto, native, web): a resumed session asks the same

    def answers(self, timeout_s: float = 0.3) -> bool:
        """True if something accepts connections at the viewer's address right now."""
        where = urlparse(self.url.replace("rerun+http", "http", 1))
        try:
            with socket.create_connection((where.hostname, where.port or 80), timeout=timeout_s):
                return True
        except OSError:
            return False


# ---- rerun -------------------------------------------------------------------------------------
_JOINT_COLORS = ((230, 90, 60), (60, 150, 230), (90, 190, 90), (200, 140, 40))


class _Stream:
    """One recording stream and how far into the trial's rows it has been sent."""

    def __init__(self, rec, keep_every: int = 1) -> None:
        self.rec = rec
        self.sent = 0
        self.keep_every = keep_every  # send every keep_every-th tick (1: all)
        self.events: list[Event] = []


# the trial-table columns the .rrd shows (the live sender copies only these)
_SENT_COLUMNS = (
    "tick",
    "time_s",
    "stick_x",
    "stick_y",
    "active_joint",
    *(f"{j}_position" for j in JOINTS),
    *(f"{j}_load" for j in JOINTS),
    "prediction",
    "cumulant",
    *(f"tactor_{t}" for t in TACTORS),
    "contact",
    "command_velocity",
)
# a tuned trial's extra columns (trial_table.TUNING_COLUMNS), sent as /tuning/...
_TUNED_COLUMNS = ("feedback_signal", "tuned_gamma", "tuned_threshold", "tuned_forecast")


class _LiveSender(threading.Thread):
    """Sends the live batches the tick thread queues, so a batch never lengthens a tick, and
    measures how far behind the viewer is (``lag_s``).

    Each batch is flushed to the viewer's server, so ``lag_s`` is how long the newest batch
    took from the tick thread to there (``delivered`` counts them). A native viewer also says
    what it holds (rerun's viewer control API, polled every ``VIEWER_POLL_S``): its newest
    ``time_s`` against the loop's. A web viewer's server cannot say what the browser has drawn.
    A failure is kept in ``error`` (and nothing more is sent); the tick thread reports it.
    """

    def __init__(self, log: RerunTrialLog, rec, url: str, clock: Callable[[], float]) -> None:
        super().__init__(name="rerun-live", daemon=True)
        self.log, self.rec, self.url, self.clock = log, rec, url, clock
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.error: Exception | None = None
        self.lag_s = 0.0
        self.delivered = 0
        self._client: Any = None  # rerun's ViewerClient; False once the viewer cannot answer
        self._next_poll_s = 0.0

    def run(self) -> None:
        while (item := self.queue.get()) is not None:
            col, events, handed_s = item
            if self.error is not None:
                continue
            try:
                self.log._send_batch(self.rec, col, events)
            except Exception as exc:  # reported by the tick thread, never raised there
                self.error = exc
                continue
            with contextlib.suppress(RuntimeError):  # timed out: the lag says so
                self.rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT_S)
            lag = self.clock() - handed_s
            if col is not None:
                lag = max(lag, self._viewer_lag(float(col["time_s"][-1]), handed_s))
            self.lag_s = lag
            self.delivered += 1

    def _viewer_lag(self, sent_s: float, handed_s: float) -> float:
        """How far behind the loop the viewer's newest ``time_s`` is (0 if it cannot say)."""
        now = self.clock()
        if self._client is False or now < self._next_poll_s:
            return 0.0
        self._next_poll_s = now + VIEWER_POLL_S
        try:
            from rerun.experimental import ViewerClient

            self._client = self._client or ViewerClient(self.url)
            state = self._client.get_state()
        except Exception:  # a web viewer's server (Unimplemented), or no such API: no poll
            self._client = False
            return 0.0
        suffix = ":" + self.log._recording_id
        for rec in state.recordings:
            if rec.store_id.endswith(suffix):
                end = next((t.end for t in rec.timelines if t.name == "time_s"), None)
                if end is not None:  # ns on a duration timeline
                    return sent_s - end / 1e9 + (now - handed_s)
        return 0.0


class RerunTrialLog:
    """One trial's ``.rrd``: static scene and blueprint at open, column batches at each ``send``.

    With ``live``, the same scene goes to that viewer too and ``send_live`` streams new rows
    to it at most every ``live.every_s`` of ``clock`` time. A live stream that fails is
    dropped with a message to ``warn``; the .rrd never depends on it.
    """

    def __init__(
        self,
        path: Path,
        recording_id: str,
        urdf_dir: Path = URDF_DIR,
        task: str = "",
        thresholds: dict[str, float] | None = None,
        metadata: dict | None = None,
        *,
        live: LiveTarget | None = None,
        clock: Callable[[], float] = time.monotonic,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        import rerun as rr

        self._rr = rr
        arm_urdf, box_urdf = urdf_dir / "xrm.urdf", urdf_dir / "workspace.urdf"
        for f in (arm_urdf, box_urdf):
            if not f.is_file():
                raise DataError(f"URDF not found: {f} (pass urdf_dir= the urdf/ folder)")
        self.path = path
        metadata = metadata or {}
        self.thresholds = dict(thresholds or {})
        self.active = active_threshold_names(self.thresholds, str(metadata.get("feedback", task)))
        self.tuned = metadata.get("feedback") == FEEDBACK_TUNED
        self._sent_columns = (*_SENT_COLUMNS, *(_TUNED_COLUMNS if self.tuned else ()))
        self._recording_id = recording_id
        self._tree = rr.urdf.UrdfTree.from_file_path(arm_urdf)
        found = [self._tree.get_joint_by_name(j) for j in JOINTS]
        joints = [j for j in found if j is not None]
        if len(joints) != len(JOINTS):
            raise DataError(f"{arm_urdf}: expected joints {list(JOINTS)}")
        self._joints = joints
        self._static = (arm_urdf, box_urdf, metadata)
        self._reach = "reach" in metadata  # a reach task: draw its targets and the fingertip
        self._trackers: dict[int, TargetTracker] = {}  # per stream: the targets replayed
        if self._reach:
            from xrm_teleop.reach.geometry import arm_geometry

            self._geom = arm_geometry(urdf_dir)
            self._reach_meta = metadata
        blueprint = trial_blueprint(self.tuned, reach=self._reach)
        rec = self._new_stream()
        rec.save(path, default_blueprint=blueprint)
        self.rec = rec
        self._file = _Stream(rec)
        self._log_static(rec)
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self._clock = clock
        self._warn = warn or (lambda message: None)
        self.live = live
        self._live: _Stream | None = None
        self._sender: _LiveSender | None = None
        self._next_live_s = 0.0
        self._handed: list[float] = []  # when each live batch was handed to the sender
        self._lagging = False
        self.live_lag_s = 0.0  # how far behind the live view is, as last measured (s)
        if live is not None:
            self._open_live(live, blueprint)

    def _new_stream(self):
        # send_properties would stamp the wall-clock start time into the file.
        rec = self._rr.RecordingStream(
            APPLICATION_ID, recording_id=self._recording_id, send_properties=False
        )
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        return rec

    def _open_live(self, live: LiveTarget, blueprint) -> None:
        # A viewer that is gone would make this stream's close wait 5 s for nothing.
        if not live.answers():
            self._warn(f"live viewer at {live.url} is not answering; trial recorded to file only")
            return
        try:
            rec = self._new_stream()
            rec.set_sinks(self._rr.GrpcSink(live.url), default_blueprint=blueprint)
            self._log_static(rec)
        except Exception as exc:  # the live view must never stop the recording
            self._warn(f"live view off for this trial: {exc}")
            return
        self._live = _Stream(rec, live.keep_every)
        self._sender = _LiveSender(self, rec, live.url, self._clock)
        self._sender.start()
        self._next_live_s = self._clock()

    def _log_static(self, rec) -> None:
        rr = self._rr
        arm_urdf, box_urdf, metadata = self._static
        rec.send_recording_name(self.path.stem)
        rec.log_file_from_path(arm_urdf, static=True)
        rec.log_file_from_path(box_urdf, static=True)
        box_root = rr.urdf.UrdfTree.from_file_path(box_urdf).root_link().name
        for robot, root in (("xrm", self._tree.root_link().name), ("workspace", box_root)):
            # without this link to the scene root, arm and box float in unrelated frames
            rec.log(
                f"/tf_roots/{robot}",
                rr.Transform3D(parent_frame="tf#/", child_frame=root),
                static=True,
            )
        names = [f"{j} (CCW +)" for j in JOINTS]
        colors = list(_JOINT_COLORS)
        step = rr.components.InterpolationMode.StepAfter
        styles: dict[str, Any] = {
            "/input/stick": rr.SeriesLines(names=["stick x", "stick y"]),
            "/servos/position": rr.SeriesLines(names=list(JOINTS), colors=colors),
            "/servos/load_signed": rr.SeriesLines(names=names, colors=colors),
            "/tactors/intensity": rr.SeriesLines(
                names=list(TACTORS), colors=colors, interpolation_mode=step
            ),
            "/learner/prediction": rr.SeriesLines(names=["prediction p_t"], widths=2.0),
            "/learner/cumulant": rr.SeriesLines(names=["shoulder load |raw| (tau)"]),
            "/controller/active_joint": rr.SeriesLines(
                names=["active joint (0=shoulder)"], interpolation_mode=step
            ),
            "/arm/contact": rr.SeriesLines(
                names=["contact (ground truth)"], interpolation_mode=step
            ),
        }
        if self.tuned:
            styles.update(
                {
                    "/tuning/forecast": rr.SeriesLines(names=["forecast (load scale)"]),
                    "/tuning/threshold": rr.SeriesLines(
                        names=["tuned threshold (active)"],
                        colors=[(220, 40, 40)],
                        widths=1.5,
                        interpolation_mode=step,
                    ),
                    "/tuning/gamma": rr.SeriesLines(
                        names=["gamma of the GVF in force"], interpolation_mode=step
                    ),
                    # a signal is a moment, not a level: points, not a line between them
                    "/tuning/signal": rr.SeriesPoints(
                        names=["signal: 1 too early, 2 too late, 3 approve, 4 disapprove"],
                        colors=[(118, 42, 131)],
                        markers=["diamond"],
                        marker_sizes=[4.0],
                    ),
                }
            )
        if self._reach:
            styles["/reach/distance_cm"] = rr.SeriesLines(
                names=["fingertip to target, cm", "target tolerance, cm"],
                colors=[(30, 150, 50), (150, 150, 150)],
                widths=[1.5, 0.75],
            )
            styles["/reach/speed_percent"] = rr.SeriesLines(
                names=["shared control: speed, % of the stick's"],
                colors=[(200, 60, 160)],
            )
        for name in self.thresholds:
            active = name in self.active
            # only the policy's own threshold switches tactors; the rest are for comparison
            label = f"{name} threshold" + (" (active)" if active else " (reference)")
            styles[f"/thresholds/{name}"] = rr.SeriesLines(
                names=[label],
                colors=[(220, 40, 40) if active else (150, 150, 150)],
                widths=1.5 if active else 0.75,
            )
        for path, style in styles.items():
            rec.log(path, style, static=True)
        rec.log(
            "/trial/metadata",
            rr.TextDocument(json.dumps(metadata, indent=2, default=json_default)),
            static=True,
        )

    def add_event(self, event: Event) -> None:
        self._file.events.append(event)
        if self._live is not None:
            self._live.events.append(event)

    def send(self, buffer: ColumnBuffer) -> None:
        """Send rows not yet sent and pending events as column batches, then flush to disk."""
        self._send(self._file, buffer)
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)

    def send_live(self, buffer: ColumnBuffer) -> None:
        """Hand new rows to the live sender if ``every_s`` has passed.

        The tick thread only copies the new rows (tens of µs); the live sender thread turns
        them into rerun columns (a few ms per batch) while the loop sleeps to its next tick.
        """
        live, sender, target = self._live, self._sender, self.live
        if live is None or sender is None or target is None:
            return
        now = self._clock()
        if now < self._next_live_s:
            return
        self._next_live_s = now + target.every_s
        if sender.error is not None:  # the live view must never stop the recording
            self._warn(f"live view stopped: {sender.error}")
            self._close_live(wait=False)
            return
        self._say_lag(sender, target, now)
        self._handed.append(now)
        sender.queue.put((*self._take(live, buffer, copy=True), now))

    def _say_lag(self, sender: _LiveSender, target: LiveTarget, now: float) -> None:
        """A warning when the live view falls behind, and a note when it has caught up."""
        pending = self._handed[sender.delivered] if len(self._handed) > sender.delivered else now
        lag = max(sender.lag_s, now - pending)  # a batch still on its way is late already
        self.live_lag_s = lag
        slack = target.every_s  # a batch's rows are up to every_s old when it goes out
        if not self._lagging and lag > slack + LIVE_LAG_WARN_S:
            self._lagging = True
            self._warn(
                f"live view {lag:.0f} s behind: the viewer is not keeping up (the recording "
                "is complete; watch from another machine, or close the viewer)"
            )
        elif self._lagging and lag < slack + LIVE_CAUGHT_UP_S:
            self._lagging = False
            self._warn(f"live view caught up ({lag:.1f} s behind)")

    def _send(self, stream: _Stream, buffer: ColumnBuffer) -> None:
        self._send_batch(stream.rec, *self._take(stream, buffer, copy=False))

    def _take(
        self, stream: _Stream, buffer: ColumnBuffer, copy: bool
    ) -> tuple[dict[str, np.ndarray] | None, list[Event]]:
        """The rows and events ``stream`` has not had yet (copies for another thread)."""
        n = len(buffer)
        a = stream.sent
        col = None
        if n > a:
            col = {name: buffer.column(name)[a:n] for name in self._sent_columns}
            keep = stream.keep_every
            if keep > 1:  # the live view's decimation: every keep-th tick, by tick number
                rows = buffer.column("tick")[a:n] % keep == 0
                col = {name: values[rows] for name, values in col.items()}
                if not len(col["tick"]):
                    col = None
            elif copy:
                col = {name: values.copy() for name, values in col.items()}
            stream.sent = n
        events, stream.events = stream.events, []
        return col, events

    def _send_batch(self, rec, col: dict[str, np.ndarray] | None, events: list[Event]) -> None:
        rr = self._rr
        if col is not None:
            ticks = col["tick"]
            index = [
                rr.TimeColumn("tick", sequence=ticks),
                rr.TimeColumn("time_s", duration=col["time_s"]),
            ]

            def scalars(path: str, data: np.ndarray) -> None:
                rec.send_columns(path, index, rr.Scalars.columns(scalars=data))

            def stack(*names: str) -> np.ndarray:
                return np.column_stack([col[c].astype(np.float64) for c in names])

            scalars("/input/stick", stack("stick_x", "stick_y"))
            scalars("/controller/active_joint", stack("active_joint"))
            scalars("/servos/position", stack(*(f"{j}_position" for j in JOINTS)))
            scalars(
                "/servos/load_signed",
                np.column_stack([signed_load(col[f"{j}_load"]) for j in JOINTS]),
            )
            scalars("/learner/prediction", stack("prediction"))
            scalars("/learner/cumulant", stack("cumulant"))
            scalars("/tactors/intensity", stack(*(f"tactor_{t}" for t in TACTORS)))
            scalars("/arm/contact", stack("contact"))
            if self.tuned:
                self._send_tuning(rec, col, index, scalars)
            for name, joint in zip(JOINTS, self._joints):
                # Present Position, not the physics angle: the view then matches a real rig
                q = (col[f"{name}_position"].astype(np.float64) - 512.0) * RAD_PER_UNIT
                transforms = joint.compute_transform_columns(q.tolist(), clamp=False)
                rec.send_columns(f"/arm/joints/{name}", index, transforms)
            if self._reach:
                self._send_fingertip(rec, index, col)
                self._send_reach_series(rec, index, col)
            if self.thresholds:
                # two points per batch draw the (constant) threshold as a line
                ends = [0, len(ticks) - 1]
                ends_index = [
                    rr.TimeColumn("tick", sequence=ticks[ends]),
                    rr.TimeColumn("time_s", duration=col["time_s"][ends]),
                ]
                for name, value in self.thresholds.items():
                    rec.send_columns(
                        f"/thresholds/{name}", ends_index, rr.Scalars.columns(scalars=[value] * 2)
                    )
        if events and self._reach:
            self._send_targets(rec, events)
        if events:
            rec.send_columns(
                "/events",
                [
                    rr.TimeColumn("tick", sequence=[max(e.tick, 0) for e in events]),
                    rr.TimeColumn("time_s", duration=[max(e.time_s, 0.0) for e in events]),
                ],
                rr.TextLog.columns(
                    text=[f"{e.kind}: {e.message}" for e in events],
                    level=["WARN" if e.kind in WARNING_KINDS else "INFO" for e in events],
                ),
            )

    def _send_fingertip(self, rec, index, col: dict[str, np.ndarray]) -> None:
        from xrm_teleop.reach.geometry import tips

        rr = self._rr
        centre = np.array([496.0, 512.0, 512.0, 512.0])
        positions = np.column_stack([col[f"{j}_position"].astype(np.float64) for j in JOINTS])
        pads = tips((positions - centre) * RAD_PER_UNIT, self._geom)
        g = self._geom
        c, s = np.cos(g.box_yaw), np.sin(g.box_yaw)
        xyz = np.column_stack(
            (c * pads[:, 0] - s * pads[:, 1], s * pads[:, 0] + c * pads[:, 1],
             np.full(len(pads), g.height))
        )  # fmt: skip
        rec.send_columns(
            "/reach/fingertip",
            index,
            rr.Points3D.columns(positions=xyz).partition([1] * len(xyz)),
        )

    def _send_reach_series(self, rec, index, col: dict[str, np.ndarray]) -> None:
        """The fingertip's distance from the target on show (cm, with the tolerance) and
        shared control's speed factor (% of what the stick asked for; gaps when it asked for
        nothing), from the same columns the analysis reads."""
        from xrm_teleop.reach.targets import TargetTracker, targets_from_metadata
        from xrm_teleop.sim.controller import scaled_deadzone

        rr = self._rr
        meta = self._reach_meta
        tracker = self._trackers.get(id(rec))
        if tracker is None:
            targets = targets_from_metadata(meta)
            period = float(meta.get("period_s", 0.05))
            tracker = TargetTracker(targets, period, self._geom)
            tracker.start()
            self._trackers[id(rec)] = tracker
        positions = np.column_stack([col[f"{j}_position"] for j in JOINTS]).tolist()
        distance, tolerance = [], []
        for tick, row in zip(col["tick"].tolist(), positions, strict=True):
            target = tracker.current
            tracker.step(row, tick)
            distance.append(tracker.distance_m * 100.0 if target is not None else np.nan)
            tolerance.append(target.tolerance_m * 100.0 if target is not None else np.nan)
        rec.send_columns(
            "/reach/distance_cm",
            index,
            rr.Scalars.columns(scalars=np.column_stack((distance, tolerance))),
        )
        reach = meta.get("reach") or {}
        top = float(reach.get("max_speed_rad_s", 1.0))
        dz = float(meta.get("controller_deadzone", 0.1))
        sign = -1.0 if reach.get("invert_x") else 1.0
        asked = np.array([scaled_deadzone(sign * x, dz) * top for x in col["stick_x"].tolist()])
        got = np.asarray(col["command_velocity"], dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            factor = np.where((asked != 0.0) & (got != 0.0), 100.0 * got / asked, np.nan)
        rec.send_columns("/reach/speed_percent", index, rr.Scalars.columns(scalars=factor))

    def _send_targets(self, rec, events: list[Event]) -> None:
        rr = self._rr
        for e in events:
            if e.kind != "target_shown":
                continue
            rec.set_time("tick", sequence=max(e.tick, 0))
            rec.set_time("time_s", duration=max(e.time_s, 0.0))
            rec.log(
                "/reach/target",
                rr.Points3D(
                    [e.data["world"]],
                    radii=[e.data.get("tolerance_m", 0.02)],
                    colors=[(30, 190, 50)],
                    labels=[f"target {e.data.get('index', 0) + 1}"],
                ),
            )

    def _send_tuning(self, rec, col, index, scalars) -> None:
        """A tuned trial: the cue's forecast, threshold and gamma; the signals as points."""
        rr = self._rr
        scalars("/tuning/forecast", col["tuned_forecast"].astype(np.float64)[:, None])
        scalars("/tuning/threshold", col["tuned_threshold"].astype(np.float64)[:, None])
        scalars("/tuning/gamma", col["tuned_gamma"].astype(np.float64)[:, None])
        signal = np.asarray(col["feedback_signal"])
        at = np.flatnonzero(signal)
        if at.size:
            rec.send_columns(
                "/tuning/signal",
                [
                    rr.TimeColumn("tick", sequence=col["tick"][at]),
                    rr.TimeColumn("time_s", duration=col["time_s"][at]),
                ],
                rr.Scalars.columns(scalars=signal[at].astype(np.float64)),
            )

    def close(self, buffer: ColumnBuffer | None = None) -> None:
        """Flush and detach the file sink (writes the .rrd footer); end the live stream.

        With ``buffer``, the live viewer first gets the rows it has not seen yet.
        """
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            self.rec.disconnect()
        finally:
            if self._live is not None and self._sender is not None and buffer is not None:
                self._sender.queue.put((*self._take(self._live, buffer, copy=True), self._clock()))
            self._close_live(wait=True)

    def _close_live(self, wait: bool) -> None:
        live, self._live = self._live, None
        sender = self._sender
        if live is None or sender is None:
            return
        sender.queue.put(None)  # after the batches already queued
        sender.join(timeout=5.0 if wait else 0.0)
        if wait and sender.error is not None:
            self._warn(f"live view: last rows not sent: {sender.error}")
        rec = live.rec
        if wait and not sender.is_alive() and self.live is not None and self.live.answers():
            # a flush that times out raises: the viewer is slow, not worth a longer stall
            with contextlib.suppress(RuntimeError):
                rec.flush(timeout_sec=2.0)
            rec.disconnect()
            return
        # The viewer went away: the SDK's disconnect waits 5 s for a last connection attempt.
        # Nobody needs to wait for that, so it happens off this thread.
        threading.Thread(target=rec.disconnect, name="rerun-live-close", daemon=True).start()


def trial_blueprint(tuned: bool = False, reach: bool = False):
    """3D arm and box beside load / prediction / tactor panels, with the event log below.

    The same for every trial: the viewer keeps one blueprint per application, so a layout
    naming one trial's threshold entities would hide another trial's (``/thresholds/**``
    takes whichever the trial has). A tuned trial adds two panels (``/tuning/...``). A reach
    trial's adds one panel (the fingertip's distance from the target, shared control's speed
    factor), a superset: opened beside a paper trial, whichever blueprint the viewer keeps
    shows both.
    """
    import rerun.blueprint as rrb

    scene = rrb.Spatial3DView(
        name="arm and box",
        origin="/",
        contents=[
            "/xrm/**",
            "/workspace/**",
            "/tf_roots/**",
            "/arm/joints/**",
            "/reach/target",
            "/reach/fingertip",
            "- /xrm/collision_geometries/**",
            "- /workspace/collision_geometries/**",
        ],
        eye_controls=rrb.EyeControls3D(
            position=EYE_POSITION, look_target=EYE_TARGET, eye_up=(0.0, 0.0, 1.0)
        ),
    )
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="stick", contents=["/input/stick", "/controller/active_joint"]),
        rrb.TimeSeriesView(
            name="Present Load, signed (CCW +, raw units)", contents=["/servos/load_signed"]
        ),
        rrb.TimeSeriesView(
            name="prediction and threshold",
            contents=["/learner/prediction", "/learner/cumulant", "/thresholds/**"],
        ),
        rrb.TimeSeriesView(name="tactors and contact", contents=["/tactors/**", "/arm/contact"]),
        rrb.TimeSeriesView(name="Present Position (raw)", contents=["/servos/position"]),
        *(
            [
                rrb.TimeSeriesView(
                    name="tuned cue: forecast and threshold (load units)",
                    contents=["/tuning/forecast", "/tuning/threshold"],
                ),
                rrb.TimeSeriesView(
                    name="tuned cue: gamma; signals (1 early, 2 late, 3 yes, 4 no)",
                    contents=["/tuning/gamma", "/tuning/signal"],
                ),
            ]
            if tuned
            else []
        ),
        *(
            [
                rrb.TimeSeriesView(
                    name="reach: fingertip to target (cm), shared-control speed (%)",
                    contents=["/reach/distance_cm", "/reach/speed_percent"],
                )
            ]
            if reach
            else []
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                scene, rrb.TextLogView(name="events", origin="/events"), row_shares=[3, 1]
            ),
            series,
            column_shares=[1, 1],
        ),
        # collapsed: the time slider and play controls, and the plots get the height
        rrb.TimePanel(timeline="time_s", state="collapsed"),
        collapse_panels=True,
    )


# ---- error handling and repair -------------------------------------------------------------
def write_trial_rrd(
    path: Path,
    buffer: ColumnBuffer,
    events: list[Event],
    *,
    recording_id: str,
    urdf_dir: Path = URDF_DIR,
    task: str = "",
    thresholds: dict[str, float] | None = None,
    metadata: dict | None = None,
) -> None:
    """Write a whole trial's ``.rrd`` at once (tmp file, then rename): the rebuild after
    rerun's writer died mid-trial. Raises if rerun or the disk fails; ``path`` is then as
    it was."""
    tmp = path.with_name(path.stem + ".rebuild.rrd")
    try:
        log = RerunTrialLog(tmp, recording_id, urdf_dir, task, thresholds, metadata)
        for event in events:
            log.add_event(event)
        try:
            log.send(buffer)
        finally:
            log.close()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def rrd_has_footer(path: Path) -> bool:
    """False for a .rrd whose writer never closed it (SIGKILL, power cut, a dead writer)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        RrdReader(path)
    return not any("no footer" in str(w.message) for w in caught)


def repair_rrd(path: Path, rerun_binary: str) -> bool:
    """Close a .rrd cut short (no footer): ``rerun rrd merge --continue-on-error`` reads every
    whole chunk and writes them with a footer; the original is replaced only on success.
    Returns True if the file was repaired; raises DataError if it cannot be read at all."""
    path = Path(path)
    try:
        if rrd_has_footer(path):
            return False
    except Exception as exc:
        raise DataError(f"{path}: not a readable rerun recording ({exc})") from None
    tmp = path.with_name(path.stem + ".repair.rrd")
    try:
        done = subprocess.run(
            [rerun_binary, "rrd", "merge", "--continue-on-error", "-o", str(tmp), str(path)],
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "RUST_LOG": "error"},
        )
        if done.returncode != 0 or not tmp.is_file():
            raise DataError(
                f"{path}: rerun could not repair it ({done.stderr.strip()[-200:]}); the viewer "
                "can still open it by a whole-file scan"
            )
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return True
