"""The kinds of task a sweep hands out, and the report's name of each stage.

`train` (one grid cell), `fqe` (one policy: ORL and OPE statistics; the
screen), `gt` (one policy: ground-truth returns), `fqe_bootstrap` (a screen
candidate's bootstrap FQE), `model` (the dataset's dynamics ensemble, once per
sweep) and `model_ope` (one policy's model-based V(s0)).
"""

TRAIN, FQE, GT, BOOTSTRAP = 'train', 'fqe', 'gt', 'fqe_bootstrap'
MODEL, MODEL_OPE = 'model', 'model_ope'
KINDS = (TRAIN, FQE, GT, BOOTSTRAP, MODEL, MODEL_OPE)

STAGE_NAMES = {TRAIN: 'training', FQE: 'FQE', GT: 'ground truth',
               BOOTSTRAP: 'bootstrap FQE', MODEL: 'model fit',
               MODEL_OPE: 'model rollouts'}


# The worker role (`nodes.*Worker.ROLE`) that runs each kind of task.
STAGE_ROLES = {TRAIN: 'learner', FQE: 'fqe', GT: 'actor', BOOTSTRAP: 'fqe',
               MODEL: 'model', MODEL_OPE: 'model'}
