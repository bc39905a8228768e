"""The kinds of task a sweep hands out, and the report's name of each stage.

`train` (one grid cell), `fqe` (one policy: ORL and OPE statistics; the
screen), `gt` (one policy: ground-truth returns), `fqe_bootstrap` (a screen
candidate's bootstrap FQE), `model` (the dataset's dynamics ensemble, once per
sweep) and `model_ope` (one policy's model-based V(s0)).
"""

import dataclasses
from typing import Any, Dict, List, Mapping, Optional, Union

TRAIN, FQE, GT, BOOTSTRAP = 'train', 'fqe', 'gt', 'fqe_bootstrap'
MODEL, MODEL_OPE = 'model', 'model_ope'
KINDS = (TRAIN, FQE, GT, BOOTSTRAP, MODEL, MODEL_OPE)

STAGE_NAMES = {TRAIN: 'training', FQE: 'FQE', GT: 'ground truth',
               BOOTSTRAP: 'bootstrap FQE', MODEL: 'model fit',
               MODEL_OPE: 'model rollouts'}


# The worker role (`nodes.*Worker.ROLE`) that runs each kind of task.
STAGE_ROLES = {TRAIN: 'learner', FQE: 'fqe', GT: 'actor', BOOTSTRAP: 'fqe',
               MODEL: 'model', MODEL_OPE: 'model'}


# The payload of each kind, as the store keeps it (JSON) and as a worker holds
# it (a record). `to_json` is what `ResultsStore.add_task` stores;
# `Task.from_lease` reads a leased task back.


class _Payload:
  """What every payload record shares: its JSON form."""

  def to_json(self) -> Dict[str, Any]:
    """Its fields as the store keeps them; an unset optional field left out."""
    return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclasses.dataclass(frozen=True)
class CellPayload(_Payload):
  """A `train` task: one grid cell."""
  cell_id: str
  algorithm: str
  hparams: Dict[str, Any]
  snapshot_steps: List[int]


@dataclasses.dataclass(frozen=True)
class PolicyPayload(_Payload):
  """An `fqe`, `gt`, `model_ope` or `fqe_bootstrap` task: one policy.

  num_replicates: the bootstrap replicates (`fqe_bootstrap` only).
  """
  policy_id: str
  path: str
  num_replicates: Optional[int] = None


@dataclasses.dataclass(frozen=True)
class ModelPayload(_Payload):
  """The `model` task: where the ensemble goes, its DynamicsConfig JSON."""
  dir: str
  config: Dict[str, Any]


Payload = Union[CellPayload, PolicyPayload, ModelPayload]
_PAYLOADS = {TRAIN: CellPayload, FQE: PolicyPayload, GT: PolicyPayload,
             BOOTSTRAP: PolicyPayload, MODEL_OPE: PolicyPayload,
             MODEL: ModelPayload}


@dataclasses.dataclass(frozen=True)
class Task:
  """A leased task as a worker holds it."""
  task_id: str
  kind: str
  payload: Payload

  @classmethod
  def from_lease(cls, task: Mapping[str, Any]) -> 'Task':
    """The record of a task as `ResultsStore.lease` hands it out (a dict)."""
    kind = task['kind']
    payload = _PAYLOADS[kind]
    names = {f.name for f in dataclasses.fields(payload)}
    # Keys a later version no longer uses are left out, so old workdirs resume.
    return cls(task['task_id'], kind, payload(
        **{k: v for k, v in task['payload'].items() if k in names}))
