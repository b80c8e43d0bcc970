#!/usr/bin/env bash
# Build the ROS 2 interface packages pick-console needs from their definitions in ros/interfaces/ and install
# them into the venv (idempotent; safe to re-run). Usage: scripts/build_ros_interfaces.sh [--force]
#
#   vision_msgs              the Detection2DArray / Detection3DArray subset of vision_msgs 4.1.1 (not on PyPI)
#   tf2_msgs                 TFMessage (not on PyPI)
#   control_msgs             the FollowJointTrajectory / GripperCommand subset of control_msgs 6.8.0 (not on PyPI)
#   pick_console_interfaces  our Pick action and DetectorStats message
#
# Needs the ros extra installed first (`pip install -e '.[ros]'`: rclpy, the message wheels and the rosidl
# generators), plus cmake, gcc and g++. Plain cmake + make with the venv as both the prefix path and the
# install prefix: the wheels install an ament prefix (share/, lib/) into the venv, and the generated
# libraries land in .venv/lib, which the ROS wheels' bootstrapper puts on LD_LIBRARY_PATH.
#
# Traps handled here:
# - The wheels' exported cmake targets (share/*/cmake/*Export.cmake) name the wheel build machine's Python
#   and numpy include directories (/opt/python/cp311-cp311/...); cmake refuses imported targets whose
#   include directories do not exist, so they are rewritten to this interpreter's before configuring.
# - catkin_pkg rejects a maintainer e-mail without a real-looking domain (our package.xml files use one).
# - rosidl_parser declares lark-parser (0.12), whose module is also called `lark`: never install `lark` 1.x
#   beside it (two distributions then own the same files).
# A package whose sources and installed stamp match is skipped; --force rebuilds everything.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=${VENV:-$ROOT/.venv}
PY=$VENV/bin/python
FORCE=0
[[ "${1:-}" == "--force" ]] && FORCE=1
PACKAGES=(vision_msgs tf2_msgs control_msgs pick_console_interfaces)

if ! "$PY" -c "import rclpy, rosidl_generator_py, geometry_msgs.msg, trajectory_msgs.msg, action_msgs.msg" 2>/dev/null; then
  echo "error: the ROS 2 wheels are not in $VENV; install them first: $PY -m pip install -e '.[ros]'" >&2
  exit 2
fi
for tool in cmake make gcc g++; do
  command -v "$tool" >/dev/null || { echo "error: $tool is needed to build the ROS 2 interfaces" >&2; exit 2; }
done

# 1. Point the wheels' exported include directories at this interpreter's.
"$PY" - "$VENV" <<'PYEOF'
import re
import sys
import sysconfig
from pathlib import Path

import numpy

venv = Path(sys.argv[1])
python_include = sysconfig.get_paths()["include"]
numpy_include = numpy.get_include()
if not (Path(python_include) / "Python.h").exists():
    sys.exit(f"error: {python_include}/Python.h is missing: install this Python's development headers")
patterns = [
    (re.compile(r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_core/include"), numpy_include),
    (re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+"), python_include),
]
fixed = 0
for path in sorted((venv / "share").glob("*/cmake/*Export*.cmake")):
    text = path.read_text()
    new = text
    for pattern, replacement in patterns:
        new = pattern.sub(replacement, new)
    if new != text:
        path.write_text(new)
        fixed += 1
print(f"==> exported include dirs -> {python_include}, {numpy_include} ({fixed} cmake files rewritten)")
PYEOF

# 2. Configure, build and install each package (order: dependencies first).
BUILD=${BUILD_DIR:-$ROOT/build/ros_interfaces}
mkdir -p "$BUILD"
export PATH="$VENV/bin:$PATH"
# Generators run the venv's Python and load the wheels' libraries.
export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export AMENT_PREFIX_PATH="$VENV"
JOBS=${JOBS:-$(nproc)}
for pkg in "${PACKAGES[@]}"; do
  src=$ROOT/ros/interfaces/$pkg
  stamp=$VENV/share/$pkg/.pick_console_sources
  digest=$(cd "$src" && find . -type f | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -d' ' -f1)
  if [[ $FORCE == 0 && -f $stamp && "$(cat "$stamp")" == "$digest" ]] \
      && "$PY" -c "import $pkg.msg" 2>/dev/null; then
    echo "==> $pkg: up to date"
    continue
  fi
  echo "==> $pkg: configure + build + install into $VENV"
  started=$(date +%s)
  rm -rf "${BUILD:?}/$pkg"
  mkdir -p "$BUILD/$pkg"
  log=$BUILD/$pkg.log
  if ! (cd "$BUILD/$pkg" \
        && cmake "$src" -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
             -DPython3_EXECUTABLE="$PY" -DPython3_FIND_STRATEGY=LOCATION -DBUILD_TESTING=OFF \
             -DCMAKE_BUILD_TYPE=Release \
        && make -j"$JOBS" \
        && make install) >"$log" 2>&1; then
    tail -40 "$log" >&2
    echo "error: building $pkg failed (full log: $log)" >&2
    exit 1
  fi
  echo "$digest" >"$stamp"
  echo "    built in $(( $(date +%s) - started )) s"
done

# 3. Check from a fresh interpreter that the types import and have their C type support.
"$PY" - <<'PYEOF'
from rclpy.type_support import check_for_type_support

from control_msgs.action import FollowJointTrajectory, GripperCommand
from control_msgs.msg import JointTolerance
from pick_console_interfaces.action import Pick
from pick_console_interfaces.msg import DetectorStats
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection2DArray, Detection3DArray

for cls in (Detection2DArray, Detection3DArray, TFMessage, JointTolerance, FollowJointTrajectory, GripperCommand,
            DetectorStats, Pick):
    check_for_type_support(cls)
print("==> ROS 2 interfaces ready: vision_msgs, tf2_msgs, control_msgs, pick_console_interfaces")
PYEOF
