"""Model-based OPE: an autoregressive dynamics ensemble, rolled out per policy.

A second estimator of a policy's value beside FQE (agents.fqe), with errors
of its own: one ensemble is fitted per dataset, and every policy is rolled
out in every member from the dataset's initial states.

  model = dynamics.train_ensemble(dataset, dynamics.DynamicsConfig())
  values = dynamics.model_values(model.ensemble, [snapshot.policy_tf],
                                 starts, horizon=1000, discount=0.99)
  values[0].v_s0, values[0].v_s0_std   # V(s0), the members' spread

Modules, one job each:

  config     DynamicsConfig, every setting and its default
  ensemble   AutoregressiveEnsemble: E models in stacked weights
  training   train_ensemble: the fit, early-stopped on held-out episodes
  rollout    model_values: P policies x E members x N starts in one graph;
             reward_curve: one policy's reward per step, member by member
  saving     the model's directory (model.json, weights)
  evaluate   what `ohs-model-ope` and the sweep's model node run
  cli        `ohs-model-ope`

State tasks only: a pixel task's images are not modelled.
Depends on agents.snapshots and offline; never on evaluation or launch.
The names below load on first use, so `ohs-model-ope --help` imports no
TensorFlow.
"""

from common import lazy

__getattr__, __dir__, __all__ = lazy.exports(__name__, {
    'DynamicsConfig': 'agents.dynamics.config',
    'DynamicsConfigError': 'agents.dynamics.config',
    'DynamicsDataError': 'agents.dynamics.training',
    'AutoregressiveEnsemble': 'agents.dynamics.ensemble',
    'ModelValue': 'agents.dynamics.rollout',
    'TrainedModel': 'agents.dynamics.training',
    'load_model': 'agents.dynamics.saving',
    'model_values': 'agents.dynamics.rollout',
    'reward_curve': 'agents.dynamics.rollout',
    'save_model': 'agents.dynamics.saving',
    'start_states': 'agents.dynamics.rollout',
    'train_ensemble': 'agents.dynamics.training',
})
