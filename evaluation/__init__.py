"""Ground truth, offline statistics, ranking metrics and the report."""

from offline import quiet as _quiet

_quiet.configure()
