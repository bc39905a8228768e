"""The report's policy: one typed record, JSON only where report.json is.

`ReportPolicy` is what the sweep hands the report for each policy (assembled
from the results store by `launch.report_policies`) and what every table,
figure and page of the report reads. `to_json()` is the policy object of
report.json (docs/contracts.md), key for key; `from_json` reads one back, from
a loaded report.json or the content `build_report` made (`of_report`).

Statistics stay the dicts the estimators give, one per critic source
(`statistics[critic]`: `v_s0`, `avg_q`, `td_err`, `soft_opc` and, for OPE,
the optional bootstrap keys); `statistic(critic, key)` reads one by its flat
key (`v_s0`, `soft_opc_p50`, ...). No TensorFlow: the report imports this.
"""

import copy
import dataclasses
from typing import Any, Dict, List, Mapping, Optional

from common import critics
from common import numbers as numbers_lib

SOFT_OPC = 'soft_opc'


def is_external(algorithm: str) -> bool:
  """Whether an algorithm's policies were trained elsewhere (no learner, no
  ORL critic); a pick of report.json names its policy's algorithm."""
  return algorithm == critics.EXTERNAL


@dataclasses.dataclass(frozen=True)
class ReportPolicy:
  """One policy of a sweep, as the report sees it.

  Attributes:
    policy_id: its unique id (`<cell_id>-<learner_steps>` for a grid cell's).
    cell_id: the grid cell that trained it (its name for a policy trained
      elsewhere).
    algorithm: the algorithm's name (`common.critics.EXTERNAL` for a policy trained
      elsewhere).
    hparams: the cell's hyperparameters ({} for a policy trained elsewhere).
    learner_steps: the learner steps of the snapshot (0 trained elsewhere).
    path: its snapshot directory (in a workdir's report, relative to it).
    actual_value: mean discounted return of its ground-truth episodes, None
      without ground truth.
    actual_value_stderr: that mean's standard error, or None.
    gt_episodes: how many ground-truth episodes it has.
    actual_value_halves: [mean of the even episodes, mean of the odd], None
      with fewer than two (`evaluation.metrics.split_halves`).
    statistics: {critic source: statistics dict}; a source is absent until
      its estimate arrives.
    data_distance: its distance from the data
      (`evaluation.policy_kernel.data_distances`), None where unknown.
  """
  policy_id: str
  algorithm: str
  cell_id: Optional[str] = None
  hparams: Mapping[str, Any] = dataclasses.field(default_factory=dict)
  learner_steps: Optional[int] = None
  path: Optional[str] = None
  actual_value: Optional[float] = None
  actual_value_stderr: Optional[float] = None
  gt_episodes: Optional[int] = 0
  actual_value_halves: Optional[List[float]] = None
  statistics: Mapping[str, Mapping[str, Any]] = dataclasses.field(
      default_factory=dict)
  data_distance: Optional[float] = None

  # report.json's key order (the file's bytes depend on it).
  _JSON_KEYS = ('policy_id', 'cell_id', 'algorithm', 'hparams',
                'learner_steps', 'path', 'actual_value', 'actual_value_stderr',
                'gt_episodes', 'actual_value_halves', 'statistics',
                'data_distance')

  def to_json(self) -> Dict[str, Any]:
    """The report.json policy object (a copy: changing it changes nothing)."""
    return {key: copy.deepcopy(getattr(self, key)) for key in self._JSON_KEYS}

  @classmethod
  def from_json(cls, obj: Mapping[str, Any]) -> 'ReportPolicy':
    """The record of a report.json policy object (unknown keys are ignored).

    Raises:
      KeyError: it has no `policy_id` or `algorithm`.
    """
    obj = copy.deepcopy(dict(obj))
    return cls(
        policy_id=obj['policy_id'], algorithm=obj['algorithm'],
        cell_id=obj.get('cell_id'), hparams=obj.get('hparams') or {},
        learner_steps=obj.get('learner_steps'), path=obj.get('path'),
        actual_value=obj.get('actual_value'),
        actual_value_stderr=obj.get('actual_value_stderr'),
        gt_episodes=obj.get('gt_episodes', 0),
        actual_value_halves=obj.get('actual_value_halves'),
        statistics=obj.get('statistics') or {},
        data_distance=obj.get('data_distance'))

  def replace(self, **changes) -> 'ReportPolicy':
    """A copy with `changes` (a record is never changed in place)."""
    return dataclasses.replace(self, **changes)

  @property
  def has_ground_truth(self) -> bool:
    return numbers_lib.is_number(self.actual_value)

  @property
  def is_external(self) -> bool:
    """Whether it was trained elsewhere (no learner, no ORL critic)."""
    return is_external(self.algorithm)

  def critic_statistics(self, critic: str) -> Mapping[str, Any]:
    """The statistics dict of one critic source, {} when it has none."""
    return (self.statistics or {}).get(critic) or {}

  def has_critic(self, critic: str) -> bool:
    return bool(self.critic_statistics(critic))

  def statistic(self, critic: str, key: str) -> float:
    """One flat statistic (`v_s0`, `soft_opc_p50`, ...), NaN when missing."""
    stats = self.critic_statistics(critic)
    if key.startswith(SOFT_OPC + '_'):
      entry = (stats.get(SOFT_OPC) or {}).get(key[len(SOFT_OPC) + 1:]) or {}
      value = entry.get('value')
    else:
      value = stats.get(key)
    return float(value) if numbers_lib.is_number(value) else float('nan')


def of_report(report: Mapping[str, Any]) -> List[ReportPolicy]:
  """The policies of a report's content (or of a loaded report.json)."""
  return [ReportPolicy.from_json(p) for p in report.get('policies') or []]
