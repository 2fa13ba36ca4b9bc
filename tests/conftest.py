import os
import signal
import tempfile

# Headless everywhere: no display, no audio device, no joystick focus needed.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# Per-rig DI-149 calibrations live in $XDG_CONFIG_HOME/xrm_teleop: tests never read or write
# the calibrations of the machine they run on.
os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="xrm-tests-config-")

# Tests Ctrl-C their children (an emulator, a session) and expect them to stop. A shell's
# background job (`make test &`, a script's `cmd &`) starts with SIGINT ignored, every child
# inherits that, and xrm-teleop keeps a signal it was started ignoring ignored (stops.install):
# the child would never stop and the test would leak it. With a handler here, the children
# start with SIGINT at its default, as from a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
