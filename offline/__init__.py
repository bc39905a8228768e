"""Datasets in the RL Unplugged DM Control Suite format: read, write, make, serve."""

from common import quiet as _quiet

_quiet.configure()
