"""Active offline policy selection: which policy to try next on the system.

aops.py is the online loop (a Gaussian process over policies, kernel from
`evaluation.policy_kernel`, prior from the critics' estimates), replay.py
replays it on a finished sweep's ground truth, synthetic.py on synthetic
grids, figures.py draws regret against the number of policies tried.
"""
