"""Ground truth, offline statistics, ranking metrics and the report."""

from common import quiet as _quiet

_quiet.configure()
