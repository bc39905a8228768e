"""RL Unplugged DM Control Suite datasets: read, write, make, serve."""

from common import quiet as _quiet

_quiet.configure()
