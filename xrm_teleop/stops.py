"""The emergency-stop registry: what goes off when the program is stopped, in one place.

The command owns the signals: ``cli.main`` (and each study worker, ``experiment.lifetime``)
installs one handler for SIGINT, SIGTERM, SIGHUP and SIGQUIT (``installed()``). Nothing else calls
``signal.signal`` or ``atexit``. A device that moves or buzzes registers what switches it off
when it opens (``register("arm: torque off", arm.emergency_off)``) and unregisters it when it
closes. A stop signal then

1. runs every registered action at once, from the handler: each on its own thread with a
   deadline, so one that fails or blocks (a write to a stuck port) never keeps another from
   running; the actions are independent, so their order does not matter;
2. the first time, raises ``Stopped`` (a ``KeyboardInterrupt``) where the program is, so the
   ordinary cleanup runs (trial closed incomplete, files written, the resume line). Later
   signals (a second Ctrl-C, the kernel's repeated SIGHUP to an orphaned worker) run the
   actions again but never interrupt that cleanup;
3. if the process is still there ``GRACE_S`` later, it runs the actions once more and exits
   with 128 + the signal number: a stop never hangs.

A process installed with ``when_idle`` (a study worker) calls it instead, without raising, for a
stop that comes while no job is running (outside ``busy()``): there is nothing to clean up, and
the next job sees ``stop_requested()`` and does not start.

At interpreter exit the actions still registered run too (one ``atexit`` hook): a device whose
close was never reached is switched off all the same.

SIGQUIT (Ctrl-\\) is a stop like the others: its default (a core dump) would leave a real arm's
torque on and the trial a journal.

Exit codes (README, "Exit codes"): ``OK`` 0, ``FAULT`` 1, ``USAGE`` 2, and ``signal_exit(N)``
= 128 + N for a command stopped by signal N (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT).

Output never ends a command: ``tolerant_output()`` makes a failed write to stdout or stderr (a
hung-up terminal's EIO, a closed pipe's EPIPE, a full disk under a redirect) a write that is
dropped, so it can neither replace a stop being handled nor abort a cleanup.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name)
    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
    if hasattr(signal, name)
)
ACTION_TIMEOUT_S = 1.0  # the longest the handler waits for the actions, all together
GRACE_S = 30.0  # after the first stop signal, the cleanup gets this long before a hard exit

OK, FAULT, USAGE = 0, 1, 2


def signal_exit(signum: int) -> int:
    """The shell's exit status for a command stopped by signal ``signum``."""
    return 128 + int(signum)


def signal_name(signum: int) -> str:
    with contextlib.suppress(ValueError):
        return signal.Signals(signum).name
    return f"signal {signum}"


class Stopped(KeyboardInterrupt):
    """A stop signal (Ctrl-C, SIGTERM, SIGHUP), raised where the program was."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal_name(signum)}")
        self.signum = signum


def stop_signal_of(exc: BaseException) -> int:
    """The signal an interrupt stands for: its own, else SIGINT (a plain Ctrl-C)."""
    return exc.signum if isinstance(exc, Stopped) else int(signal.SIGINT)


@dataclass(eq=False)
class Registration:
    """One registered stop action; ``cancel()`` (or ``unregister``) when the device closed."""

    what: str
    action: Callable[[], None]
    errors: list[str] = field(default_factory=list)  # what went wrong when it ran

    def cancel(self) -> None:
        unregister(self)


_ids = itertools.count()
_actions: dict[int, Registration] = {}  # plain dict ops: safe from the handler, no lock taken
_atexit_hooked = False


def register(what: str, action: Callable[[], None]) -> Registration:
    """Run ``action`` on any stop signal and at exit until it is unregistered.

    ``action`` must be quick, safe to run more than once and safe from any thread (it runs on
    a helper thread while the main thread is paused wherever the signal found it).
    """
    global _atexit_hooked
    reg = Registration(what, action)
    _actions[next(_ids)] = reg
    if not _atexit_hooked:
        _atexit_hooked = True
        atexit.register(_at_exit)
    return reg


def unregister(reg: Registration | None) -> None:
    if reg is None:
        return
    for key, value in list(_actions.items()):
        if value is reg:
            _actions.pop(key, None)


@contextlib.contextmanager
def registered(what: str, action: Callable[[], None]) -> Iterator[Registration]:
    """``register`` for the duration of a block."""
    reg = register(what, action)
    try:
        yield reg
    finally:
        unregister(reg)


def actions() -> list[str]:
    """What is registered now (for the tests and a status line)."""
    return [reg.what for reg in list(_actions.values())]


def run_actions(timeout_s: float = ACTION_TIMEOUT_S) -> list[str]:
    """Run every registered action, each on its own thread; returns what did not finish
    cleanly within ``timeout_s`` (all together)."""
    regs = list(_actions.values())
    if not regs:
        return []
    threads = []
    for reg in regs:

        def run(reg: Registration = reg) -> None:
            try:
                reg.action()
            except BaseException as exc:  # one action's failure is its own
                reg.errors.append(repr(exc))

        t = threading.Thread(target=run, name=f"stop: {reg.what}", daemon=True)
        t.start()
        threads.append((reg, t))
    deadline = time.monotonic() + timeout_s
    failed = []
    for reg, t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
        if t.is_alive():
            failed.append(f"{reg.what}: still running after {timeout_s:g} s")
        elif reg.errors:
            failed.append(f"{reg.what}: {reg.errors[-1]}")
    return failed


# ---- the signal handler ---------------------------------------------------------------------
@dataclass
class _State:
    installed: bool = False
    previous: dict[int, object] = field(default_factory=dict)
    first: int | None = None  # the first stop signal this process received
    count: int = 0
    busy: int = 0  # jobs running (a worker's busy() blocks)
    when_idle: Callable[[int], None] | None = None
    timer: threading.Timer | None = None


_state = _State()


def stop_requested() -> int | None:
    """The first stop signal received since ``install`` (None if none came)."""
    return _state.first


def _say(text: str) -> None:
    """One line to stderr, straight to the descriptor; never raises (the terminal may be gone)."""
    with contextlib.suppress(Exception):
        os.write(2, (text.rstrip("\n") + "\n").encode("utf-8", "replace"))


def _hard_exit(signum: int) -> None:
    run_actions()
    _say(
        f"xrm-teleop: cleanup after {signal_name(signum)} did not finish in {GRACE_S:g} s; "
        "exiting now (devices were switched off)"
    )
    os._exit(signal_exit(signum))


def _handler(signum: int, frame: object) -> None:
    st = _state
    st.count += 1
    first = st.first is None
    if first:
        st.first = signum
    failed = run_actions()
    for line in failed if first else ():
        _say(f"xrm-teleop: stop action {line}")
    if st.when_idle is not None and st.busy == 0:
        st.when_idle(signum)  # a worker between jobs: nothing to clean up
        return
    if not first:
        return  # never interrupt the cleanup the first one started
    st.timer = threading.Timer(GRACE_S, _hard_exit, (signum,))
    st.timer.daemon = True
    st.timer.start()
    raise Stopped(signum)


def stop_now(signum: int) -> None:
    """Stop as if ``signum`` had come (e.g. the terminal hung up without a SIGHUP reaching us):
    the actions run and ``Stopped`` is raised, also when a stop is already under way."""
    _handler(signum, None)
    raise Stopped(signum)


def install(when_idle: Callable[[int], None] | None = None) -> bool:
    """Install the handler for SIGINT, SIGTERM and SIGHUP (once; main thread only). A signal
    the process was started ignoring (``nohup`` ignores SIGHUP) stays ignored.

    Returns False when it cannot be installed here (not the main thread)."""
    st = _state
    if st.installed:
        return True
    if threading.current_thread() is not threading.main_thread():
        return False
    previous = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) == signal.SIG_IGN:
            continue  # `nohup`, or a shell's background job: the user asked for it ignored
        previous[int(sig)] = signal.signal(sig, _handler)
    st.installed, st.previous, st.when_idle = True, previous, when_idle
    st.first, st.count, st.busy = None, 0, 0
    return True


def uninstall() -> None:
    """Put the previous handlers back and forget any stop (an in-process command ended)."""
    st = _state
    if not st.installed:
        return
    if st.timer is not None:
        st.timer.cancel()
    for sig, old in st.previous.items():
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(sig, old)  # type: ignore[arg-type]
    _state.__init__()  # type: ignore[misc]


@contextlib.contextmanager
def installed(when_idle: Callable[[int], None] | None = None) -> Iterator[None]:
    """The handler for the duration of a command (``cli.main``)."""
    done = install(when_idle)
    try:
        yield
    finally:
        if done:
            uninstall()


@contextlib.contextmanager
def busy() -> Iterator[None]:
    """A job is running: a stop raises ``Stopped`` in it (see ``idle_exit``)."""
    _state.busy += 1
    try:
        yield
    finally:
        _state.busy -= 1


@contextlib.contextmanager
def sheltered() -> Iterator[None]:
    """The stop signals blocked for the duration of a block that starts a helper process (the
    multiprocessing resource tracker): the helper inherits the block, so a terminal's hang-up,
    which signals the whole foreground process group, cannot kill it under the command's
    cleanup. A stop that comes meanwhile is delivered here when the block ends, not lost."""
    mask = getattr(signal, "pthread_sigmask", None)
    if mask is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = mask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        mask(signal.SIG_SETMASK, old)


def _at_exit() -> None:
    if _actions:
        run_actions()


def say(text: str, file=None) -> bool:
    """Print ``text`` to ``file`` (stderr); False instead of an error when it is gone."""
    try:
        print(text, file=file or sys.stderr, flush=True)
        return True
    except (OSError, ValueError):
        return False


class _TolerantStream:
    """A text stream whose writes never raise: once one fails (EIO, EPIPE, ENOSPC, closed), it
    and every later one is dropped. Everything else is the wrapped stream's."""

    def __init__(self, stream) -> None:
        self._stream = stream
        self.failed: BaseException | None = None

    def write(self, text: str) -> int:
        if self.failed is None:
            try:
                return self._stream.write(text)
            except (OSError, ValueError) as exc:
                self.failed = exc
        return len(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def flush(self) -> None:
        if self.failed is None:
            try:
                self._stream.flush()
            except (OSError, ValueError) as exc:
                self.failed = exc

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def tolerant_output() -> Iterator[None]:
    """sys.stdout and sys.stderr as ``_TolerantStream`` for the duration of a command."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (
        s if s is None or isinstance(s, _TolerantStream) else _TolerantStream(s) for s in saved
    )
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved
