"""The PyBullet window for the experimenter (``session --view``, ``sweep --gui``).

The window never costs the 20 Hz loop a tick: the physics stays a DIRECT client in this
process, and ``GuiMirror`` draws the arm in a PyBullet GUI client of its own, in a child
process (``python -m xrm_teleop.sim.gui_view``) at a lower priority, which shows the joint
angles the loop sends it each tick. (A GUI client in the loop's own process made every PyBullet
call of the tick wait for the window's next frame: with software GL on two cores, 67-84 % of
the ticks were late.) Sending never blocks: a frame the window is too slow to take is dropped,
and the next one carries the latest pose. The window draws what the physics did, so a trial
with ``--view`` is the same, tick for tick, as one without.

The child lives exactly as long as the loop's process: it exits when its pipe closes (also
when the parent dies) and on Linux is SIGTERMed if the parent is killed. Closing the window
ends only the window: the trial goes on.

Also here: refuse cleanly without an X display, keep PyBullet's console chatter out of the
experimenter console, hide the debug panels and frame the camera on the arm and its box.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import math
import os
import select
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from xrm_teleop.errors import DeviceError
from xrm_teleop.quiet import native_output_to_log
from xrm_teleop.sim.bullet import pybullet as p

GUI_WINDOW = "--width=1200 --height=800"
# From above and to the right of the subject: the arm, the four walls and the floor in view.
CAMERA_YAW_DEG = -20.0
CAMERA_PITCH_DEG = -55.0
# distance = margin x (radius of the arm and box's bounding box) / tan(half the field of view)
CAMERA_MARGIN = 0.9
GUI_FLAGS = "`session --view` or `sweep --gui`"


def check_gui_display() -> None:
    """DeviceError unless an X display answers: ``p.GUI`` without one ends the process.

    PyBullet's window is X11 only (DISPLAY; a Wayland session provides one via XWayland).
    With DISPLAY set but no server behind it, PyBullet exits with status 1 and no exception,
    so the display is opened once here first.
    """
    display = os.environ.get("DISPLAY")
    if not display:
        raise DeviceError(
            f"the PyBullet window ({GUI_FLAGS}) needs a display and DISPLAY is not set; "
            "leave the flag off to run headless, or run under Xvfb (xvfb-run)"
        )
    name = ctypes.util.find_library("X11")
    if name is None:
        raise DeviceError(f"the PyBullet window ({GUI_FLAGS}) needs libX11, which is missing")
    x11 = ctypes.CDLL(name)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        raise DeviceError(
            f"the PyBullet window ({GUI_FLAGS}): cannot open display {display!r} (no X server "
            "there?); leave the flag off to run headless"
        )
    x11.XCloseDisplay(handle)


def connect_gui() -> int:
    """A PyBullet GUI client with the debug panels hidden (quietly)."""
    check_gui_display()
    with native_output_to_log("pybullet GUI"):  # GL and thread start-up notes
        client = p.connect(p.GUI, options=GUI_WINDOW)
        # the explorer, parameter and synthetic-camera panels cover a third of the window
        # and show nothing about this arm
        for flag in (
            p.COV_ENABLE_GUI,
            p.COV_ENABLE_RGB_BUFFER_PREVIEW,
            p.COV_ENABLE_DEPTH_BUFFER_PREVIEW,
            p.COV_ENABLE_SEGMENTATION_MARK_PREVIEW,
        ):
            p.configureDebugVisualizer(flag, 0, physicsClientId=client)
    return client


def frame_camera(client: int, bodies: tuple[int, ...]) -> tuple[float, list[float]]:
    """Point the GUI camera at ``bodies`` (the arm and its box) so that they fill the view.

    PyBullet's default camera sits 5 m from the origin, where the 27 cm box is a speck.
    Returns the distance and the target.
    """
    lo, hi = [math.inf] * 3, [-math.inf] * 3
    for body in bodies:
        for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
            a, b = p.getAABB(body, link, physicsClientId=client)
            lo = [min(x, y) for x, y in zip(lo, a)]
            hi = [max(x, y) for x, y in zip(hi, b)]
    centre = [(x + y) / 2 for x, y in zip(lo, hi)]
    radius = math.dist(lo, hi) / 2
    # the debug camera's vertical field of view is about 60 degrees
    distance = CAMERA_MARGIN * radius / math.tan(math.radians(30))
    p.resetDebugVisualizerCamera(
        distance, CAMERA_YAW_DEG, CAMERA_PITCH_DEG, centre, physicsClientId=client
    )
    return distance, centre


# ---- the window in a process of its own -------------------------------------------------
VIEW_NICE = 10  # below the loop: a window rendering in software takes a core
POSE = struct.Struct("<4d")  # the four joint angles, rad: one frame on the pipe
IDLE_REDRAW_S = 0.25  # with no new pose (between trials), still a frame this often
FRAME_S = 1 / 15  # the window's frame period at most: smooth enough to watch
READY_TIMEOUT_S = 60.0
_PR_SET_PDEATHSIG = 1
log = logging.getLogger(__name__)


def _child_setup() -> None:
    """Between fork and exec: SIGTERM when the parent dies (Linux), and the idle scheduling
    class (every thread the window starts inherits it): it runs only on CPU time nobody else
    wants, so a waking loop always gets the core at once. Elsewhere, a lower priority."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # type: ignore[attr-defined]
    except (AttributeError, OSError):
        os.nice(VIEW_NICE)


class GuiMirror:
    """The PyBullet window of the arm and its box, drawn by a child process from the joint
    angles ``show`` sends; see the module doc."""

    def __init__(self, urdf_dir: Path) -> None:
        check_gui_display()
        read_end, self._pipe = os.pipe()
        self._log = tempfile.TemporaryFile(mode="w+b")  # noqa: SIM115 (closed in close())
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "xrm_teleop.sim.gui_view", str(urdf_dir)],
                # Mesa's software renderer would draw each frame on every core at once
                env={"LP_NUM_THREADS": "1", **os.environ},
                stdin=read_end,
                stdout=subprocess.PIPE,
                stderr=self._log,
                preexec_fn=_child_setup,
            )
        finally:
            os.close(read_end)
        os.set_blocking(self._pipe, False)
        self.alive = True
        self.dropped = 0  # frames the window was too slow to take
        try:
            self.camera = self._wait_ready()
        except BaseException:
            self.close()
            raise

    def _wait_ready(self) -> tuple[float, ...]:
        """The child's "ready" line: the window is open, framed on the arm; its camera as
        (width px, height px, distance m, target x, y, z m)."""
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], READY_TIMEOUT_S)
        line = self.proc.stdout.readline().decode(errors="replace").split() if ready else []
        if not line or line[0] != "ready":
            code = self.proc.poll()
            how = f"its process exited with status {code}" if code is not None else "no answer"
            raise DeviceError(
                f"the PyBullet window ({GUI_FLAGS}) did not open ({how}): "
                f"{self._log_tail() or 'no output'}"
            )
        return tuple(float(v) for v in line[1:])

    def _log_tail(self) -> str:
        self._log.seek(0)
        text = self._log.read().decode(errors="replace")
        lines = [x.strip() for x in text.splitlines() if x.strip()]
        return " | ".join(lines[-3:])

    def show(self, q: tuple[float, ...]) -> None:
        """Send the pose; never waits (a full pipe drops the frame, a closed window is off)."""
        if not self.alive:
            return
        try:
            os.write(self._pipe, POSE.pack(*q))
        except BlockingIOError:
            self.dropped += 1
        except OSError:  # the window was closed: the trial goes on without it
            self.alive = False
            log.warning("the PyBullet window was closed; the trial goes on without it")

    def close(self) -> None:
        self.alive = False
        with contextlib.suppress(OSError):
            os.close(self._pipe)  # the child reads end of file and exits
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()


def _mirror_main(urdf_dir: Path) -> int:
    """The child: open the window, then show each pose read from stdin until it closes."""
    report = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)  # PyBullet's C chatter goes to the parent's log, never to our report line
    client = connect_gui()
    with native_output_to_log("pybullet GUI"):
        body = p.loadURDF(
            str(urdf_dir / "xrm.urdf"),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
        box_urdf = str(urdf_dir / "workspace.urdf")
        box = p.loadURDF(box_urdf, useFixedBase=True, physicsClientId=client)
    distance, target = frame_camera(client, (body, box))
    joints = range(p.getNumJoints(body, physicsClientId=client))
    # nothing moves here but by resetJointState: no gravity, no contacts; and a frame is drawn
    # only at each stepSimulation, i.e. once per pose (not as fast as the CPU allows)
    p.setGravity(0, 0, 0, physicsClientId=client)
    for b in (body, box):
        for link in range(-1, p.getNumJoints(b, physicsClientId=client)):
            p.setCollisionFilterGroupMask(b, link, 0, 0, physicsClientId=client)
    p.configureDebugVisualizer(p.COV_ENABLE_SINGLE_STEP_RENDERING, 1, physicsClientId=client)
    # the window takes the camera with a frame; until then it reports PyBullet's default
    deadline = time.monotonic() + 10.0
    while True:
        p.stepSimulation(physicsClientId=client)
        camera = p.getDebugVisualizerCamera(physicsClientId=client)
        if abs(camera[10] - distance) < 1e-3 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    width, height, distance, target = camera[0], camera[1], camera[10], camera[11]
    print("ready", width, height, f"{distance:.4f}", *(f"{v:.4f}" for v in target), file=report)
    report.flush()
    stdin = sys.stdin.buffer.fileno()
    pending = b""
    while p.isConnected(client):
        ready, _, _ = select.select([stdin], [], [], IDLE_REDRAW_S)
        if ready:
            chunk = os.read(stdin, 1 << 16)
            if not chunk:
                break  # the loop's process closed the pipe (or died)
            pending += chunk
            whole = len(pending) // POSE.size * POSE.size
            if whole:
                q = POSE.unpack_from(pending, whole - POSE.size)  # the latest pose only
                pending = pending[whole:]
                for joint, angle in zip(joints, q):
                    p.resetJointState(body, joint, angle, physicsClientId=client)
        # a frame: the new pose, or (between trials) the camera the experimenter moved
        p.stepSimulation(physicsClientId=client)
        time.sleep(FRAME_S)  # at most this many frames a second, whatever the CPU allows
    with contextlib.suppress(Exception):
        p.disconnect(client)
    return 0


if __name__ == "__main__":
    sys.exit(_mirror_main(Path(sys.argv[1])))
