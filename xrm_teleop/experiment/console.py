"""The experimenter console (terminal, rich): what is happening, and keys to steer it.

Shows subject, task, countdown, live shoulder load and prediction bars with their
thresholds, tactor states, active joint, every device's status and the latest warnings.
Keys (no Enter needed): Enter/s start a task, p pause/resume, a abort the task (everything
recorded is kept), m mark an event, q stop the session after this task. With the keyboard as
the stick, the arrows move the active joint and space/tab switch joints in the same terminal:
``devices/terminal_keys.py`` reads the terminal once for both.

The live table has a fixed height and never wraps, so nothing stale is left on screen when a
line changes; it is cleared at the end of a task (also after Ctrl-C) and replaced by a one-line
summary, so the shell prompt comes back on a clean line.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections import deque
from typing import Any, cast

from rich.console import Console
from rich.live import Live
from rich.table import Table
from rich.text import Text

from xrm_teleop import stops
from xrm_teleop.devices.terminal_keys import TerminalKeys, terminal_keys
from xrm_teleop.events import WARNING_KINDS, Event
from xrm_teleop.paper import FEEDBACK_PREDICTIVE, LOAD_FEEDBACK
from xrm_teleop.questionnaire import ITEMS, WorkloadAnswers, parse_score
from xrm_teleop.signals import JOINTS, TACTORS

_SKIP_REST = object()  # Esc during the questionnaire
WARNING_LINES = 3  # the warnings area's fixed height
CONTROL_KEYS = "p pause · a abort task · m mark · q stop after this task"
KEYBOARD_KEYS = "arrows ←/→ move the active joint · space or tab switch joint"
STICK_KEYS = "the stick moves the active joint · flick it up (or its button) to switch joint"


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
        self.console = console or Console(stderr=True)
        self.keys: Any = keys if keys is not None else (terminal_keys() if interactive else None)
        self.interactive = bool(interactive and self.keys is not None and self.keys.enabled)
        self.warnings: deque[str] = deque(maxlen=WARNING_LINES)
        self.devices: dict[str, str] = {}
        self._live: Live | None = None
        self._holding_keys = False
        self._last_draw = 0.0
        self._state: dict = {}
        self._typed_ahead = ""
        self._pred_full = 0.0
        self._gone = False  # the terminal stopped taking output (hung up)

    # -- session hooks --
    def begin_task(self, session, task, index: int, threshold: float | None, n_ticks: int) -> None:
        """Show the task; ``n_ticks`` is the trial's length as the session runs it."""
        self.session = session
        self.task = task
        self.index = index
        self.threshold = threshold
        self.period = session.protocol.arm.period_s
        self.n_ticks = n_ticks
        self.uses_keyboard = session.input_device.kind == "keyboard"
        session.control.poll = self.poll if self.interactive else None
        for event in session.events.events:  # what the devices said before this task
            self._note_device(event)
        session.events.subscribe(self._on_event)
        self._pred_full = 0.0
        self._state = {}
        with contextlib.suppress(OSError):  # a hung-up terminal: _print notes it below
            self.console.rule(f"[bold]{session.subject} · task {index}: {task.kind}")
        self._print(task.text, markup=False)  # the protocol's words
        if self.interactive:
            self._hold_keys()
            keys = KEYBOARD_KEYS if self.uses_keyboard else STICK_KEYS
            self._print(f"[dim]{keys}\n{CONTROL_KEYS}")

    def wait_for_start(self, task) -> bool:
        """Blocks until Enter/s (start) or q (quit). Non-interactive: starts at once."""
        if not self.interactive:
            return True
        for name, state in sorted(self.devices.items()):
            if state.startswith(("LOST", "FAILED")):  # the trial would be flagged
                self._print(f"[bold red]{name} {state}[/]: fix it before starting this task")
        self._print("[bold]Enter[/] or [bold]s[/] to start, [bold]q[/] to quit the session")
        while True:
            key = self._next_key()
            if key in "\r\ns":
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
        if self._live is None:
            self._live = Live(
                self._render(),
                console=self.console,
                auto_refresh=False,
                # on a terminal it is cleared at the end and a summary line replaces it;
                # redirected to a file, the last table is kept as the record
                transient=self.console.is_terminal,
                vertical_overflow="crop",
            )
            self._live.__enter__()
        self._live.update(self._render(), refresh=True)

    def _stop(self) -> None:
        if self._live is not None:
            live, self._live = self._live, None
            with contextlib.suppress(OSError):  # a hung-up terminal takes no more output
                live.__exit__(None, None, None)
        self._release_keys()
        self.session.events.unsubscribe(self._on_event)
        self.session.control.poll = None

    def cancel_task(self, task) -> None:
        """The experimenter quit at the start prompt: nothing was recorded."""
        self._stop()
        self._print(f"task {task.kind}: not started; the session stops here")

    def end_task(self, task, ticks: int, n_ticks: int) -> None:
        """After a trial, also after Ctrl-C: the live table goes, one summary line stays."""
        self._stop()
        status = "complete" if ticks == n_ticks > 0 else "INCOMPLETE (kept)"
        faults = [
            f"{name}: {state}"
            for name, state in self.devices.items()
            if state.startswith(("LOST", "FAILED"))
        ]
        line = f"task {task.kind}: {ticks} of {n_ticks} ticks, {status}"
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
        control, events = self.session.control, self.session.events
        chars = self._read_chars()
        if not chars:
            self._check_terminal()
        for ch in chars:
            if ch == "p":
                control.paused = not control.paused
                events.emit(
                    "pause" if control.paused else "resume",
                    "experimenter paused" if control.paused else "experimenter resumed",
                )
            elif ch == "a":
                control.abort, control.reason = True, "aborted by experimenter"
                events.emit("abort", "experimenter aborted the task; recorded ticks kept")
            elif ch == "m":
                events.emit("mark", "experimenter mark", source="experimenter")
            elif ch == "q" and not control.quit_after_task:
                control.quit_after_task = True
                events.emit("quit", "experimenter asked to stop the session after this task")
            if self._live is not None:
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
            self.warnings.append(f"{event.time_s:7.1f}s {event.message}")

    # -- workload questionnaire --
    def ask_workload(self, subject: str, task, kind: str) -> WorkloadAnswers:
        """Ask each subscale at the console; Enter alone skips an item, Esc skips the rest."""
        items = ITEMS[kind]
        self.console.rule(f"[bold]{kind.upper()} after task {task.kind}")
        self.console.print(
            "Read each question to the subject; type their rating 0-100 and press Enter. "
            "Enter alone skips a question, Esc skips the rest.",
            highlight=False,
        )
        scores: dict[str, float | None] = {item.name: None for item in items}
        self._hold_keys()
        try:
            for n, item in enumerate(items, start=1):
                self.console.print(
                    f"[bold]{n}/{len(items)} {item.label}[/]: {item.question} "
                    f"(0 = {item.low}, 100 = {item.high})",
                    highlight=False,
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
        answered = "console" if any(v is not None for v in scores.values()) else "skipped"
        return WorkloadAnswers(subject, task.kind, kind, answered, scores)

    def _read_score(self):
        typed = ""
        self._echo("> ")
        while True:
            ch = self._next_key()
            if ch in "\r\n":
                try:
                    value = parse_score(typed)
                except ValueError:
                    self._echo(f"\n  {typed!r} is not a rating 0-100; type it again\n> ")
                    typed = ""
                    continue
                self._echo("\n")
                return value
            if ch == "\x1b":
                self._echo(" (skipped the rest)\n")
                return _SKIP_REST
            if ch in "\x7f\b":
                if typed:
                    typed = typed[:-1]
                    self._echo("\b \b")
            elif ch.isdigit() or ch == ".":
                typed += ch
                self._echo(ch)

    def _echo(self, text: str) -> None:
        with contextlib.suppress(OSError):  # a hung-up terminal
            self.console.file.write(text)
            self.console.file.flush()

    # -- drawing: a fixed number of lines, none wrapped --
    def _render(self) -> Table:
        st = self._state
        table = Table.grid(padding=(0, 1))
        table.add_column(justify="right", style="bold", no_wrap=True)
        table.add_column(no_wrap=True, overflow="ellipsis")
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
        table.add_row("time left", f"{int(remaining // 60):d}:{remaining % 60:04.1f}")
        load = r.readings.load_magnitude()
        load_thr = self.threshold if self.task.feedback in LOAD_FEEDBACK else None
        table.add_row("load", Text.assemble(bar(load, 1023, load_thr), f" {load:4d}"))
        pred_thr = self.threshold if self.task.feedback == FEEDBACK_PREDICTIVE else None
        # fixed for the task so the bar does not rescale under the experimenter's eyes
        self._pred_full = max(self._pred_full, 1023.0, (pred_thr or 0) * 2, abs(r.pred.value) * 1.2)
        table.add_row(
            "prediction",
            Text.assemble(bar(r.pred.value, self._pred_full, pred_thr), f" {r.pred.value:7.0f}"),
        )
        tactors = "  ".join(
            f"{name}:{'■' if level > 0 else '□'}"
            for name, level in zip(TACTORS, r.cue.intensity, strict=True)
        )
        table.add_row("tactors", tactors)
        table.add_row("active joint", JOINTS[r.command.active_joint])
        for label, text in reach_lines(getattr(self.session, "reach", None), self.task):
            table.add_row(label, Text(text))
        table.add_row(
            "input", Text("ok") if r.sample.ok else Text(f"LOST: {r.sample.detail}", style="red")
        )
        for name, state in sorted(self.devices.items()):
            bad = state.startswith(("LOST", "FAILED"))
            table.add_row(name, Text(state, style="red" if bad else ""))
        lines = list(self.warnings) + [""] * (WARNING_LINES - len(self.warnings))
        for n, line in enumerate(lines):
            table.add_row("warnings" if n == 0 else "", Text(line, style="yellow"))
        if self.interactive:
            table.add_row("keys", Text(KEYBOARD_KEYS if self.uses_keyboard else STICK_KEYS))
            table.add_row("", Text(CONTROL_KEYS))
        return table
