"""Launchpad programs of the sweep: grids, coordinator, results store, nodes, CLIs."""

from common import quiet as _quiet

_quiet.configure()
