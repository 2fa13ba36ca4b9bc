"""The experimenter console (terminal, rich): what is happening, and keys to steer it.

Before each task it prints the task's instructions, the thresholds in force (calibrated or the
paper's, with both numbers), which tactors the subject feels, and the keys. During the task a
live table shows subject, task, countdown, live shoulder load and prediction bars with their
thresholds, tactor states, active joint, every device's status, this task's warnings and the
last key the experimenter pressed. Keys (no Enter needed): Enter/s start a task, p
pause/resume, a abort the task (everything recorded is kept), m mark an event, q stop the
session after this task; each is acknowledged on screen. With the keyboard as the stick, the
arrows move the active joint and space/tab switch joints in the same terminal:
``devices/terminal_keys.py`` reads the terminal once for both.

Legibility rules: the labels have a fixed width and every value is one line cut to the
terminal's width (``…``), so a long device message never squeezes the table; warnings belong to
the task they happened in (stamped with its time); a terminal that changes size gets the
screen redrawn, not a ghost of the old table. The table is cleared at the end of a task (also
after Ctrl-C) and replaced by a one-line summary, so the shell prompt comes back on a clean
line. With stderr redirected to a file there is no live table: each task's last table and its
summary line are written once, as a record.

Other parts of the session add to it through two lists: ``key_actions`` (a ``ConsoleKey`` per
key, shown in the help line) and ``rows`` (functions giving extra table rows).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from xrm_teleop import stops
from xrm_teleop.devices.terminal_keys import TerminalKeys, terminal_keys
from xrm_teleop.events import WARNING_KINDS, Event
from xrm_teleop.feedback_signals import (
    CONSOLE_KEYS,
    LABELS,
    SignalCounter,
    emit_signal,
)
from xrm_teleop.paper import (
    FEEDBACK_NONE,
    FEEDBACK_PREDICTIVE,
    FEEDBACK_TUNED,
    LOAD_FEEDBACK,
    PAPER_THRESHOLDS,
)
from xrm_teleop.predict.thresholds import Thresholds
from xrm_teleop.questionnaire import ITEMS, WorkloadAnswers, parse_score
from xrm_teleop.signals import JOINTS, TACTORS

_SKIP_REST = object()  # Esc during the questionnaire
WARNING_LINES = 3  # the warnings area's fixed height
LABEL_WIDTH = 12  # the labels' column: "active joint"
KEYBOARD_KEYS = "arrows ←/→ move the active joint · space or tab switch joint"
STICK_KEYS = "the stick moves the active joint · flick it up (or its button) to switch joint"
# the events the EventLog also logs; while the live table shows them, not twice on the screen
_EVENT_LOGGER = "xrm_teleop"


@dataclass
class ConsoleKey:
    """One experimenter key: ``act(console)`` does it and returns what to acknowledge on screen
    (None: nothing happened, e.g. q pressed twice)."""

    key: str
    label: str  # the help line's words, after the key
    act: Callable[[ExperimenterConsole], str | None]


def _pause(console: ExperimenterConsole) -> str:
    control = console.session.control
    control.paused = not control.paused
    console.session.events.emit(
        "pause" if control.paused else "resume",
        "experimenter paused" if control.paused else "experimenter resumed",
    )
    return "paused (p resumes)" if control.paused else "resumed"


def _abort(console: ExperimenterConsole) -> str:
    control = console.session.control
    control.abort, control.reason = True, "aborted by experimenter"
    console.session.events.emit("abort", "experimenter aborted the task; recorded ticks kept")
    return "task aborted; recorded ticks kept"


def _mark(console: ExperimenterConsole) -> str:
    console.marks += 1
    event = console.session.events.emit("mark", "experimenter mark", source="experimenter")
    return f"mark {console.marks} at {_clock(event.time_s)} (in events.jsonl)"


def _quit(console: ExperimenterConsole) -> str | None:
    control = console.session.control
    if control.quit_after_task:
        return None
    control.quit_after_task = True
    console.session.events.emit("quit", "experimenter asked to stop the session after this task")
    return "the session stops after this task"


DEFAULT_KEYS = (
    ConsoleKey("p", "pause", _pause),
    ConsoleKey("a", "abort task", _abort),
    ConsoleKey("m", "mark", _mark),
    ConsoleKey("q", "stop after this task", _quit),
)


def _signal_key(key: str, signal_name: str) -> ConsoleKey:
    def send(console: ExperimenterConsole) -> str:
        emit_signal(console.session.events, signal_name, "console")
        return f"{LABELS[signal_name]} sent ({console.signals.total} this task)"

    return ConsoleKey(key, LABELS[signal_name], send)


# The user's judgements of the feedback (feedback_signals.py): taken in every task, listed on
# screen in a tuned task, the one that adapts to them.
SIGNAL_KEYS: dict[str, ConsoleKey] = {k: _signal_key(k, s) for k, s in CONSOLE_KEYS.items()}


def _clock(seconds: float) -> str:
    seconds = max(0.0, seconds)
    return f"{int(seconds // 60):d}:{seconds % 60:04.1f}"


def bar(value: float, full: float, threshold: float | None, width: int = 40) -> Text:
    """A horizontal bar with the threshold marked as '|'."""
    filled = int(max(0.0, min(1.0, value / full)) * width) if full > 0 else 0
    cells = ["█"] * filled + ["·"] * (width - filled)
    style = "green"
    if threshold is not None and full > 0:
        mark = min(width - 1, max(0, int(threshold / full * width)))
        cells[mark] = "|"
        if value > threshold:
            style = "red"
    return Text("".join(cells), style=style)


def device_status(event: Event) -> str | None:
    """What a device event says about its device now (None: not a status)."""
    if event.kind == "device_status":
        return str(event.data.get("state") or event.message)
    if event.kind == "device_lost":
        return f"LOST: {event.message}"
    if event.kind == "device_back":
        return "ok (back)"
    if event.kind == "device_error":
        return f"FAILED: {event.message}"
    return None


def is_down(state: str) -> bool:
    """A device state that means cues or the stick are not getting through (shown red):
    the lost/failed events' own words, and the devices' states ("lost", "failing")."""
    return state.lower().startswith(("lost", "failed", "failing"))


def describe_threshold(thresholds: Thresholds | None, policy: str) -> str:
    """The threshold ``policy`` uses and where it came from, e.g. "187 (calibrated from this
    subject's training noise; paper 420)"."""
    value = thresholds.of(policy) if thresholds is not None else None
    if thresholds is None or value is None:
        return "none (no tactor feedback in this task)"
    paper = PAPER_THRESHOLDS.get(policy)
    cal = thresholds.calibration
    calibrated = getattr(cal, policy, None) if cal is not None else None
    if thresholds.source == "auto" and calibrated is not None and value == float(calibrated):
        where = "calibrated from this subject's training noise"
    elif paper is not None and value == paper:
        where = "the paper's"
        if calibrated is not None:
            where += f"; calibrated would be {calibrated:.0f}"
    else:
        where = "set by the protocol"
    if paper is not None and value != paper:
        where += f"; paper {paper:g}"
    return f"{value:.0f} ({where})"


def terminal_console() -> Console:
    """Rich on stderr, sized by the terminal itself: an exported COLUMNS/LINES (some shells and
    tmux servers carry a stale one) would fix the width and defeat the redraw on resize."""
    environ = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    return Console(stderr=True, _environ=environ)


class _EventEcho(logging.Filter):
    """Drops the EventLog's own log lines: the live table shows those events."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.module != "events"


def _cm(metres: float) -> str:
    return "-" if metres != metres else f"{metres * 100:.1f} cm"


def reach_lines(reach, task) -> list[tuple[str, str]]:
    """A reach task's rows: the target on show, the pad's distance from it, the assist."""
    if reach is None or reach.tracker is None or not getattr(task, "is_reach", False):
        return []
    tracker = reach.tracker
    target = tracker.current
    if target is None:
        where = "all targets done"
    else:
        side = "left" if target.v > 0 else "right"
        where = (
            f"{target.index + 1}: {target.u * 100:.0f} cm out, {abs(target.v) * 100:.0f} cm "
            f"{side}{', near a wall' if target.near_wall else ''} · fingertip "
            f"{_cm(tracker.distance_m)} off (in: < {target.tolerance_m * 100:.0f} cm)"
        )
    state = reach.assist.state
    mode = "adaptive list" if reach.assist.adaptive else "fixed list"
    if reach.assist.autonomy > 0:
        mode += f", shared control: speed x{state.speed_factor:.2f}"
        if state.in_contact:
            mode += " (meeting a wall: not slowed)"
    order = ""
    if reach.assist.adaptive and state.order:
        order = " · next: " + " > ".join(JOINTS[j] for j in state.order[:3])
    return [
        ("target", where),
        ("reached", f"{tracker.reached} targets"),
        ("control", mode + order),
    ]


class ExperimenterConsole:
    """Live view of a running session; ``interactive`` enables the keys."""

    refresh_s = 0.1

    def __init__(
        self,
        interactive: bool = True,
        console: Console | None = None,
        keys: TerminalKeys | None = None,
    ) -> None:
        self.console = console or terminal_console()
        self.keys: Any = keys if keys is not None else (terminal_keys() if interactive else None)
        self.interactive = bool(interactive and self.keys is not None and self.keys.enabled)
        self.key_actions: list[ConsoleKey] = list(DEFAULT_KEYS)
        # extra rows: each gets the console and the tick's result, gives (label, value) or None
        self.rows: list[Callable[[ExperimenterConsole, Any], tuple[str, Text | str] | None]] = []
        self.warnings: deque[str] = deque(maxlen=WARNING_LINES)
        self.devices: dict[str, str] = {}
        self.marks = 0
        self.acknowledged = ""  # what the last key did, on screen
        self._live: Live | None = None
        self._size: tuple[int, int] | None = None
        self._holding_keys = False
        self._last_draw = 0.0
        self._state: dict = {}
        self._typed_ahead = ""
        self._pred_full = 0.0
        self._header: list[tuple[str, bool]] = []  # the task's header lines (text, markup)
        self._tactors: list[str] = []  # what the subject feels, this task
        self._echo_filter = _EventEcho()
        self._gone = False  # the terminal stopped taking output (hung up)
        self.signals = SignalCounter()  # the user's feedback signals in this task

    @property
    def control_keys(self) -> str:
        return " · ".join(f"{k.key} {k.label}" for k in self.key_actions)

    # -- session hooks --
    def begin_task(
        self,
        session,
        task,
        index: int,
        threshold: float | None,
        n_ticks: int,
        thresholds: Thresholds | None = None,
    ) -> None:
        """Show the task; ``n_ticks`` is the trial's length as the session runs it;
        ``thresholds`` (predict.thresholds.Thresholds) says where each value came from."""
        self.session = session
        self.task = task
        self.index = index
        self.threshold = threshold
        self.thresholds = thresholds
        self.period = session.protocol.arm.period_s
        self.n_ticks = n_ticks
        session.control.poll = self.poll if self.interactive else None
        for event in session.events.events:  # what the devices said before this task
            self._note_device(event)
        session.events.subscribe(self._on_event)
        self.warnings.clear()  # warnings belong to the task they happened in
        self.acknowledged = ""
        self.signals.reset()
        session.events.subscribe(self.signals)
        self._pred_full = 0.0
        self._state = {}
        self._tactors = self._live_tactors()
        self._header = self._task_header()
        self._print_header()
        if self.interactive:
            self._hold_keys()
        else:
            self._prestart()

    def _prestart(self) -> None:
        """The live table's first drawing, before the trial's clock starts: it costs the most,
        and inside the first tick it would make the next one late."""
        with contextlib.suppress(OSError):
            self._draw()

    def _task_header(self) -> list[tuple[str, bool]]:
        """The lines printed before the task (and again after a resize): (text, markup)."""
        task = self.task
        lines = [(task.text, False)]  # the protocol's words
        if task.feedback != FEEDBACK_NONE:
            lines.append(
                (f"threshold: {describe_threshold(self.thresholds, task.feedback)}", False)
            )
        lines.append(self._tactor_line())
        if self.interactive:
            lines.append((f"[dim]{escape(self._stick_keys())}\n{self.control_keys}", True))
            if self._tuned:
                lines.append((f"[dim]feedback: {self.signal_keys}", True))
        return lines

    def _tactor_line(self) -> tuple[str, bool]:
        live = self._tactors
        choice = getattr(self.session, "tactors", None)
        how = " (the default; --tactors to choose)" if getattr(choice, "default", False) else ""
        if live:
            return (f"tactors: {', '.join(live)}{how}", False)
        if self.task.feedback != FEEDBACK_NONE:
            return (
                "[bold yellow]tactors: none[/] - the subject feels nothing in this feedback "
                "task (--tactors none)",
                True,
            )
        return ("tactors: none", False)

    def _live_tactors(self) -> list[str]:
        from xrm_teleop.devices.tactors import describe_renderers

        rig = getattr(self.session, "rig", None)
        return describe_renderers(rig.tactors) if rig is not None else []

    def _stick_keys(self) -> str:
        rig = getattr(self.session, "rig", None)
        if self.session.input_device.kind != "keyboard":
            return STICK_KEYS
        help_line = getattr(getattr(rig, "input", None), "key_help", None)
        if rig is None or help_line is None:
            return KEYBOARD_KEYS
        return help_line(rig.controller.config.max_speed_rad_s)

    def _print_header(self) -> None:
        with contextlib.suppress(OSError):  # a hung-up terminal: _print notes it below
            self.console.rule(f"[bold]{self.session.subject} · task {self.index}: {self.task.kind}")
        for text, markup in self._header:
            self._print(text, markup=markup)

    def wait_for_start(self, task) -> bool:
        """Blocks until Enter/s (start) or q (quit). Non-interactive: starts at once."""
        if not self.interactive:
            return True
        for name, state in sorted(self.devices.items()):
            if is_down(state):  # the trial would be flagged
                self._print(f"[bold red]{name} {state}[/]: fix it before starting this task")
            else:
                self._print(f"{name}: {state}", markup=False)
        self._print("[bold]Enter[/] or [bold]s[/] to start, [bold]q[/] to quit the session")
        while True:
            key = self._next_key()
            if key in "\r\ns":
                self._prestart()
                return True
            if key == "q":
                return False

    def on_tick(self, k: int, result) -> None:
        self._state = {"k": k, "r": result}
        now = time.monotonic()
        if self._gone or (now - self._last_draw < self.refresh_s and k + 1 < self.n_ticks):
            return
        self._last_draw = now
        try:
            self._draw()
        except OSError:  # the terminal is gone (EIO after a hang-up): stop drawing
            self._gone = True

    def _draw(self) -> None:
        if not self.console.is_terminal:
            return  # a file gets the last table once, at the end of the task
        size = (self.console.size.width, self.console.size.height)
        if self._live is not None and size != self._size:
            self._redraw_all()
        self._size = size
        if self._live is None:
            self._start_live()
        assert self._live is not None
        self._live.update(self._render(), refresh=True)

    def _start_live(self) -> None:
        logging.getLogger(_EVENT_LOGGER).addFilter(self._echo_filter)
        self._live = Live(
            self._render(),
            console=self.console,
            auto_refresh=False,
            transient=True,  # cleared at the end; a summary line replaces it
            vertical_overflow="crop",
        )
        self._live.__enter__()

    def _redraw_all(self) -> None:
        """The terminal changed size: its reflowed lines would leave a ghost of the old table
        above the new one, so the screen is cleared and the task's header printed again."""
        live, self._live = self._live, None
        if live is not None:
            with contextlib.suppress(Exception):
                live.__exit__(None, None, None)
        self.console.file.write("\x1b[H\x1b[2J")  # home, clear the screen (not the scrollback)
        self.console.file.flush()
        self._print_header()

    def _close_live(self) -> None:
        logging.getLogger(_EVENT_LOGGER).removeFilter(self._echo_filter)
        if self._live is not None:
            live, self._live = self._live, None
            with contextlib.suppress(OSError):  # a hung-up terminal takes no more output
                live.__exit__(None, None, None)

    def _stop(self) -> None:
        self._close_live()
        self._release_keys()
        self.session.events.unsubscribe(self._on_event)
        self.session.events.unsubscribe(self.signals)
        self.session.control.poll = None

    def cancel_task(self, task) -> None:
        """The experimenter quit at the start prompt: nothing was recorded."""
        self._stop()
        self._print(f"task {task.kind}: not started; the session stops here")

    def end_task(self, task, ticks: int, n_ticks: int) -> None:
        """After a trial, also after Ctrl-C: the live table goes, one summary line stays."""
        self._stop()
        if not self.console.is_terminal and self._state and not self._gone:
            with contextlib.suppress(OSError):
                self.console.print(self._render())  # the record of how the task ended
        status = "complete" if ticks == n_ticks > 0 else "INCOMPLETE (kept)"
        faults = [
            f"{name}: {state}"
            for name, state in self.devices.items()
            if is_down(state)
        ]
        line = f"task {task.kind}: {ticks} of {n_ticks} ticks, {status}"
        if self.signals.total:
            line += f"; feedback signals: {self.signals.text()}"
        self._print(line + (f"; {'; '.join(faults)}" if faults else ""), markup=False)

    def _print(self, text: str, markup: bool = True) -> None:
        """A line for the experimenter; nothing (no error) once the terminal is gone."""
        if self._gone:
            return
        try:
            self.console.print(text, markup=markup, highlight=False)
        except OSError:
            self._gone = True

    # -- keys --
    def _hold_keys(self) -> None:
        if self.keys is not None and not self._holding_keys:
            self.keys.__enter__()
            self._holding_keys = True

    def _release_keys(self) -> None:
        if self._holding_keys:
            self.keys.__exit__(None, None, None)
            self._holding_keys = False

    def _read_chars(self) -> str:
        return self.keys.take_chars() if self.keys is not None else ""

    def _next_key(self) -> str:
        """One key press, waiting for it; a terminal may deliver several in one read."""
        while not self._typed_ahead:
            self._typed_ahead = self._read_chars()
            if not self._typed_ahead:
                self._check_terminal()
                time.sleep(0.02)
        ch, self._typed_ahead = self._typed_ahead[0], self._typed_ahead[1:]
        return ch

    def _check_terminal(self) -> None:
        """The terminal hung up (end of file) with no SIGHUP reaching us (``nohup``): no key
        can ever come, so the session stops as for a hang-up."""
        if getattr(self.keys, "gone", False):
            self._gone = True
            stops.stop_now(signal.SIGHUP)

    def poll(self) -> None:
        """Called every tick (and while paused): act on the experimenter's keys."""
        chars = self._read_chars()
        if not chars:
            self._check_terminal()
        actions = {k.key: k for k in self.key_actions}
        for ch in chars:
            action = actions.get(ch) or SIGNAL_KEYS.get(ch)
            if action is None:
                continue
            said = action.act(self)
            if said is not None:
                self.acknowledged = f"{ch}: {said}"
            if self._live is not None:
                with contextlib.suppress(OSError):
                    self._live.update(self._render(), refresh=True)

    def _note_device(self, event: Event) -> None:
        """A device event's news about its device, for the status lines."""
        device = event.data.get("device")
        status = device_status(event) if device else None
        if status is not None:
            self.devices[str(device)] = status

    def _on_event(self, event: Event) -> None:
        self._note_device(event)
        if event.kind in WARNING_KINDS:
            self.warnings.append(f"{_clock(event.time_s)} {event.message}")

    # -- workload questionnaire --
    def ask_workload(self, subject: str, task, kind: str) -> WorkloadAnswers:
        """Ask each subscale at the console; Enter alone skips an item, Esc skips the rest."""
        items = ITEMS[kind]
        self.console.rule(f"[bold]{kind.upper()} after task {task.kind}")
        self._print(
            "Read each question to the subject; type their rating 0-100 and press Enter. "
            "Enter alone skips a question, Esc skips the rest."
        )
        scores: dict[str, float | None] = {item.name: None for item in items}
        self._hold_keys()
        try:
            for n, item in enumerate(items, start=1):
                self._print(
                    f"[bold]{n}/{len(items)} {item.label}[/]: {item.question} "
                    f"(0 = {item.low}, 100 = {item.high})"
                )
                value = self._read_score()
                if value is _SKIP_REST:
                    break
                scores[item.name] = cast(float | None, value)
        except KeyboardInterrupt as stop:  # the session keeps the ratings typed so far
            stop.answers = WorkloadAnswers(  # type: ignore[attr-defined]
                subject, task.kind, kind, "interrupted", scores
            )
            raise
        finally:
            self._release_keys()
        given = sum(v is not None for v in scores.values())
        answered = "console" if given else "skipped"
        if 0 < given < len(items):
            self._print(
                f"[yellow]{given} of {len(items)} subscales answered[/]: this task's index is "
                "partial (flagged in workload.csv and the analysis)"
            )
        return WorkloadAnswers(subject, task.kind, kind, answered, scores)

    def _read_score(self):
        """One rating as it is typed: every key echoed, Backspace edits, Enter checks it."""
        typed = ""
        self._echo("> ")
        while True:
            ch = self._next_key()
            if ch in "\r\n":
                try:
                    value = parse_score(typed)
                except ValueError:
                    self._echo(
                        f"\n  {typed.strip()!r} is not a rating: type a number from 0 to 100 "
                        "(Enter alone skips this question, Esc the rest)\n> "
                    )
                    typed = ""
                    continue
                self._echo("(skipped)\n" if value is None else "\n")
                return value
            if ch == "\x1b":
                self._echo(" (skipped the rest)\n")
                return _SKIP_REST
            if ch in "\x7f\b":
                if typed:
                    typed = typed[:-1]
                    self._echo("\b \b")
            elif ch.isprintable():
                typed += ch  # echoed as typed; Enter says whether it is a rating
                self._echo(ch)

    def _echo(self, text: str) -> None:
        with contextlib.suppress(OSError):  # a hung-up terminal
            self.console.file.write(text)
            self.console.file.flush()

    # -- drawing: fixed labels, every value one line cut to the width --
    def _render(self) -> Table:
        st = self._state
        table = Table.grid(padding=(0, 1), expand=False)
        table.add_column(
            justify="right",
            style="bold",
            no_wrap=True,
            min_width=LABEL_WIDTH,
            max_width=LABEL_WIDTH,
        )
        table.add_column(no_wrap=True, overflow="ellipsis", max_width=self._value_width())
        if not st:
            table.add_row("waiting", "")
            return table
        k, r = st["k"], st["r"]
        control = self.session.control
        remaining = max(0.0, (self.n_ticks - k - 1) * self.period)
        flags = (" [PAUSED]" if control.paused else "") + (
            " [stopping after this task]" if control.quit_after_task else ""
        )
        # Text, not str: rich would read "[PAUSED]" and our other brackets as markup
        table.add_row(
            "subject", Text(f"{self.session.subject}   task {self.index}: {self.task.kind}{flags}")
        )
        table.add_row("time left", _clock(remaining))
        load = r.readings.load_magnitude()
        load_thr = self.threshold if self.task.feedback in LOAD_FEEDBACK else None
        width = self._bar_width()
        table.add_row("load", Text.assemble(bar(load, 1023, load_thr, width), f" {load:4d}"))
        pred_thr = self.threshold if self.task.feedback == FEEDBACK_PREDICTIVE else None
        # fixed for the task so the bar does not rescale under the experimenter's eyes
        self._pred_full = max(self._pred_full, 1023.0, (pred_thr or 0) * 2, abs(r.pred.value) * 1.2)
        table.add_row(
            "prediction",
            Text.assemble(
                bar(r.pred.value, self._pred_full, pred_thr, width), f" {r.pred.value:7.0f}"
            ),
        )
        if self.task.feedback != FEEDBACK_NONE:
            policy = self.task.feedback
            table.add_row(
                "threshold", Text(f"{policy} {describe_threshold(self.thresholds, policy)}")
            )
        cues = "  ".join(
            f"{name}:{'■' if level > 0 else '□'}"
            for name, level in zip(TACTORS, r.cue.intensity, strict=True)
        )
        live = self._tactors
        if live:
            tactors = Text(f"{cues}  → {', '.join(live)}")
        elif self.task.feedback != FEEDBACK_NONE:
            tactors = Text.assemble(cues, ("  → none: the subject feels nothing", "yellow"))
        else:
            tactors = Text(cues)
        table.add_row("tactors", tactors)
        if self._tuned:
            table.add_row("signals", Text(f"{self.signals.total}: {self.signals.text()}"))
        table.add_row("active joint", JOINTS[r.command.active_joint])
        for label, text in reach_lines(getattr(self.session, "reach", None), self.task):
            table.add_row(label, Text(text))
        table.add_row(
            "input", Text("ok") if r.sample.ok else Text(f"LOST: {r.sample.detail}", style="red")
        )
        for name, state in sorted(self.devices.items()):
            bad = is_down(state)
            table.add_row(name, Text(state, style="red" if bad else ""))
        for row in self.rows:
            extra = row(self, r)
            if extra is not None:
                table.add_row(extra[0], extra[1])
        lines = list(self.warnings) + [""] * (WARNING_LINES - len(self.warnings))
        for n, line in enumerate(lines):
            table.add_row("warnings" if n == 0 else "", Text(line, style="yellow"))
        if self.interactive:
            table.add_row("last key", Text(self.acknowledged or "-", style="cyan"))
            table.add_row("keys", Text(self._stick_keys()))
            table.add_row("", Text(self.control_keys))
            if self._tuned:
                table.add_row("", Text(f"feedback: {self.signal_keys}"))
        return table

    @property
    def signal_keys(self) -> str:
        return " · ".join(f"{k.key} {k.label}" for k in SIGNAL_KEYS.values())

    @property
    def _tuned(self) -> bool:
        """A tuned task: the feedback keys and the signal count are on screen."""
        return getattr(self, "task", None) is not None and self.task.feedback == FEEDBACK_TUNED

    def _bar_width(self) -> int:
        """The bars shrink with a narrow terminal, so the numbers beside them stay in view."""
        return max(10, min(40, self._value_width() - 9))

    def _value_width(self) -> int:
        """The value column: the terminal's width less the labels (never below 20)."""
        return max(20, self.console.size.width - LABEL_WIDTH - 1)
