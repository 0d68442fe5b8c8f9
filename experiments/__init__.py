"""Thesis experiments: `python -m experiments.<name> [--quick] [--out DIR]`; see `reproduce`."""

import os
import sys

# The rendered rollouts use MuJoCo's offscreen renderer, which reads MUJOCO_GL when mujoco is
# first imported: on a Linux machine without a display only EGL (Mesa or NVIDIA) can work.
if sys.platform == "linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")
