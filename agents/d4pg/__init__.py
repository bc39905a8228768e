"""Offline D4PG learner."""

from agents.d4pg.learning import D4PGConfig
from agents.d4pg.learning import D4PGLearner
