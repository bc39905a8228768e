"""The two critics a policy's statistics come from, by their names everywhere.

A policy's statistics (V(s0), Soft OPC, avg_q, td_err; agents/statistics.py)
are computed twice, once per critic (the paper's Sec. 4):

- ORL: the learner's own critic, saved in its snapshot (none for a policy
  trained elsewhere);
- OPE: the critic Fitted Q Evaluation re-fits for the snapshot's policy.

These names key results.sqlite's statistics rows, report.json's policy
`statistics` and metric `critic` fields, and the report's tables.
"""

ORL = 'orl'
OPE = 'ope'
# In the order the report shows them.
CRITICS = (ORL, OPE)
