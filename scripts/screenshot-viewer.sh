#!/usr/bin/env bash
# Look at the review and the PyBullet window as a person would, and keep the pictures.
#
#   scripts/screenshot-viewer.sh [OUT_DIR]        (default: docs/)
#
# 1. records a short seeded session (simulated subject sim-03, seed 0, 30 s tasks);
# 2. opens its predictive trial with `xrm-teleop view --web` and screenshots the web viewer
#    in headless Chromium (software GL: ANGLE on SwiftShader), once it has loaded;
# 3. runs a real-time session with `--view` under Xvfb and screenshots the PyBullet window.
# Writes OUT_DIR/rerun-review.png and OUT_DIR/pybullet-view.png. Needs chromium, Xvfb and
# ImageMagick's `import` (apt-get install chromium xvfb imagemagick). Every process it starts
# is stopped when it ends, however it ends. Takes one to two minutes.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
out=$(mkdir -p "${1:-$repo/docs}" && cd "${1:-$repo/docs}" && pwd)
xrm=${XRM_TELEOP:-$repo/.venv/bin/xrm-teleop}
py=${PYTHON:-$repo/.venv/bin/python}
for tool in chromium Xvfb import; do
    command -v "$tool" >/dev/null || { echo "screenshot-viewer: $tool is not installed" >&2; exit 2; }
done
[ -x "$xrm" ] || { echo "screenshot-viewer: $xrm not found (make test installs it)" >&2; exit 2; }

work=$(mktemp -d)
pids=()
cleanup() {
    for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
    for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
    rm -rf "$work"
}
trap cleanup EXIT
export SDL_VIDEODRIVER=dummy SDL_AUDIODRIVER=dummy

wait_for_line() {  # FILE PATTERN SECONDS: print the first line of FILE matching PATTERN
    local deadline=$((SECONDS + $3))
    until grep -m1 -- "$2" "$1" 2>/dev/null; do
        [ $SECONDS -lt $deadline ] || { echo "screenshot-viewer: no '$2' in $1:" >&2; cat "$1" >&2; exit 1; }
        sleep 0.5
    done
}

# ---- 1. a short seeded session ---------------------------------------------------------------
# The paper's protocol with noise-calibrated thresholds (as `study` runs it): with the fixed
# 900 the predictive tactor is on nearly all the time on this learner's scale (docs/findings.md).
paper=$("$py" -c 'import pathlib, xrm_teleop; print(pathlib.Path(xrm_teleop.__file__).parent / "data" / "paper-protocol.toml")')
sed 's/^thresholds = "paper"/thresholds = "auto"/' "$paper" >"$work/protocol.toml"
grep -q '^thresholds = "auto"' "$work/protocol.toml"
echo "recording a seeded session ..." >&2
"$xrm" session --subject S01 --input sim:sim-03 --non-interactive --task-seconds 30 --seed 0 \
    --protocol "$work/protocol.toml" --subjects-dir "$work/subjects" >"$work/session.log" 2>&1
trial=$(ls "$work"/subjects/S01/sessions/*/04-predictive.rrd)

# ---- 2. the web viewer in headless Chromium --------------------------------------------------
"$xrm" view "$trial" --web >"$work/view.log" 2>&1 &
pids+=($!)
url=$(wait_for_line "$work/view.log" "web viewer: http" 60 | sed 's/^web viewer: //')
echo "screenshotting $url (the viewer takes tens of seconds to load in software GL) ..." >&2
"$py" "$repo/scripts/cdp_screenshot.py" "$url" "$out/rerun-review.png" \
    --size 1600x1000 --wait 240 --settle 25 >&2

# ---- 3. the PyBullet window under Xvfb ---------------------------------------------------------
display=""
for n in $(seq 120 139); do
    [ -e "/tmp/.X11-unix/X$n" ] || { display=":$n"; break; }
done
[ -n "$display" ] || { echo "screenshot-viewer: no free X display number" >&2; exit 1; }
Xvfb "$display" -screen 0 1200x800x24 -nolisten tcp >"$work/xvfb.log" 2>&1 &
pids+=($!)
until [ -e "/tmp/.X11-unix/X${display#:}" ]; do sleep 0.2; done
DISPLAY=$display "$xrm" session --subject S02 --input sim:sim-03 --non-interactive \
    --task-seconds 20 --seed 0 --tasks training --clock realtime --view \
    --subjects-dir "$work/subjects" >"$work/view-session.log" 2>&1 &
pids+=($!)
wait_for_line "$work/view-session.log" "task 1: training" 60 >/dev/null
sleep 8  # the arm well into its sweep
import -display "$display" -window root "$out/pybullet-view.png"
echo "$out/rerun-review.png"
echo "$out/pybullet-view.png"
