"""Fitted Q Evaluation (paper Algorithm 1, Appendix E) of frozen policies.

FQE re-fits a critic for an evaluation policy pi_e with the shared critic
update (Eq. 1, `agents.critic`) and the policy frozen: a' = pi_e(s').

  result = fqe.fitted_q_evaluation(snapshot, dataset, fqe.FQEConfig())
  results = fqe.vectorized_fitted_q_evaluation(snapshots, dataset, config)
  fqe.save_fqe_critic(result, snapshot.path)  # fqe_critic/ and fqe.json

Modules, one job each:

  config             FQEConfig, every setting and its default
  errors             FQEDivergedError, PolicySpecError
  policies           pi_e as FQE calls it (EvaluatedPolicy), checked
  initial_critic     the value support and the seeded critic every fit starts
                     from
  stacked            K critics in stacked weights and their update
  sampler            batches of an in-memory dataset sampled in the graph
  bootstrap          replicates as episode counts; the V(s0) interval
  convergence        the stopping rule of each policy's fit
  member_statistics  the statistics of all K critics at once
  learning           FQELearner: the K critics' updates
  run                run_fqe / fitted_q_evaluation: the curve and FQEResults
  vectorized         vectorized_fitted_q_evaluation: long lists in groups
  saving             fqe_critic/ and fqe.json in a snapshot directory
  synthetic          datasets with closed-form values
  cli                `ohs-fqe`

Depends on agents.compiled_learner/critic/encoders/networks/snapshots/
statistics and offline; never on evaluation or launch.

The names below load on first use, so `ohs-fqe --help` imports no
TensorFlow.
"""

from common import lazy

__getattr__, __dir__, __all__ = lazy.exports(__name__, {
    'FQEConfig': 'agents.fqe.config',
    'FQEConfigError': 'agents.fqe.config',
    'FQEDivergedError': 'agents.fqe.errors',
    'FQELearner': 'agents.fqe.learning',
    'FQEResult': 'agents.fqe.run',
    'PolicySpecError': 'agents.fqe.errors',
    'fitted_q_evaluation': 'agents.fqe.run',
    'save_fqe_critic': 'agents.fqe.saving',
    'vectorized_fitted_q_evaluation': 'agents.fqe.vectorized',
})
