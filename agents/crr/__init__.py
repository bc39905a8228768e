"""Critic Regularized Regression learner."""

from agents.crr.learning import crr_weight
from agents.crr.learning import CRR_MODES
from agents.crr.learning import CRRConfig
from agents.crr.learning import CRRLearner
