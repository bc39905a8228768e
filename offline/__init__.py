"""RL Unplugged DM Control Suite datasets: read, write, make, serve."""

from common import quiet as _quiet

_quiet.configure()

import os as _os

# Pixel tasks render through MuJoCo's OpenGL backends; EGL runs headless on a
# CPU with Debian's libegl1, libegl-mesa0 and libgl1-mesa-dri (the README's
# set-up installs them). Set MUJOCO_GL=osmesa (libosmesa6) to use OSMesa.
# Set before dm_control is first imported, which reads it once.
_os.environ.setdefault('MUJOCO_GL', 'egl')
