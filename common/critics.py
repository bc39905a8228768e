"""The two critics a policy's statistics come from, by their names everywhere.

A policy's statistics (V(s0), Soft OPC, avg_q, td_err; agents/statistics.py)
are computed twice, once per critic (the paper's Sec. 4), and its V(s0) once
more by a model of the data's dynamics:

- ORL: the learner's own critic, saved in its snapshot (none for a policy
  trained elsewhere);
- OPE: the critic Fitted Q Evaluation re-fits for the snapshot's policy;
- MODEL: rollouts of the policy in an ensemble of autoregressive dynamics
  models fitted to the dataset (agents/dynamics; V(s0) only, with the
  members' spread `v_s0_std`; state tasks only).

These names key results.sqlite's statistics rows, report.json's policy
`statistics` and metric `critic` fields, and the report's tables.
"""

ORL = 'orl'
OPE = 'ope'
MODEL = 'model'
# In the order the report shows them.
CRITICS = (ORL, OPE, MODEL)
# The statistics each source gives (None: all of agents/statistics.py's).
STATISTICS = {ORL: None, OPE: None, MODEL: ('v_s0',)}

# The algorithm name of a policy trained elsewhere (`ohs-sweep --policies`,
# agents/external.py): it has no critic of its own, so no ORL statistics.
EXTERNAL = 'external'

# How the report and its figures name each source.
DISPLAY_NAMES = {ORL: 'ORL', OPE: 'OPE', MODEL: 'Model'}


def display_name(critic: str) -> str:
  return DISPLAY_NAMES.get(critic, critic.upper())
