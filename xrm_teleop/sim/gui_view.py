"""The PyBullet window for the experimenter (``session --view``, ``sweep --gui``).

``Arm(gui=True)`` uses these: refuse cleanly without an X display, keep PyBullet's console
chatter out of the experimenter console, hide the debug panels and frame the camera on the
arm and its box.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os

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
