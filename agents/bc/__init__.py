"""Behaviour cloning learner."""

from agents.bc.learning import BCConfig
from agents.bc.learning import BCLearner
