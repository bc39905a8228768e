"""Datasets in the RL Unplugged DM Control Suite format: read, write, make, serve."""

from offline import quiet as _quiet

_quiet.configure()
