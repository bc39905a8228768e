"""Fitted Q Evaluation (paper Algorithm 1, Appendix E) of frozen policies.

FQE re-fits a critic for an evaluation policy pi_e with the shared critic
update (Eq. 1, `agents.critic`) and the policy frozen: a' = pi_e(s').

  result = fqe.fitted_q_evaluation(snapshot, dataset, fqe.FQEConfig())
  results = fqe.vectorized_fitted_q_evaluation(snapshots, dataset, config)
  fqe.save_fqe_critic(result, snapshot.path)  # fqe_critic/ and fqe.json

Modules: config (FQEConfig), stacked (K critics in stacked weights and their
update), learning (FQELearner, fitted_q_evaluation), vectorized, saving,
synthetic (datasets with closed-form values), cli (`ohs-fqe`). Depends on
agents.networks/critic/snapshots, evaluation.statistics and offline.

The names below load on first use, so `ohs-fqe --help` imports no
TensorFlow.
"""

import importlib

_EXPORTS = {
    'FQEConfig': 'agents.fqe.config',
    'FQEConfigError': 'agents.fqe.config',
    'FQEDivergedError': 'agents.fqe.learning',
    'FQELearner': 'agents.fqe.learning',
    'FQEResult': 'agents.fqe.learning',
    'PolicySpecError': 'agents.fqe.learning',
    'fitted_q_evaluation': 'agents.fqe.learning',
    'save_fqe_critic': 'agents.fqe.saving',
    'vectorized_fitted_q_evaluation': 'agents.fqe.vectorized',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
  if name in _EXPORTS:
    return getattr(importlib.import_module(_EXPORTS[name]), name)
  raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__():
  return __all__
