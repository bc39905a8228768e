"""Acme-style offline learners (BC, CRR, D4PG) and FQE sharing one critic update."""

from common import quiet as _quiet

_quiet.configure()
