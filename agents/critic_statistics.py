"""A critic's statistics as one typed record, JSON only where they are stored.

Every estimator of a policy's value returns a `CriticStatistics`: the
snapshot's own critic and FQE's (`agents.statistics.compute_statistics`,
`agents.fqe.member_statistics`), FQE's points along its fit and its bootstrap
(`agents.fqe.run`, `agents.fqe.bootstrap`) and the dynamics model's rollouts
(`agents.dynamics.rollout.ModelValue.statistics`). The sweep's nodes hand the
records to the coordinator (Courier pickles them), which stores `to_json()`
in results.sqlite; from there the report reads the JSON (its policies'
`statistics`, docs/contracts.md).

`to_json()` is that dict key for key and in its order (results.sqlite and
report.json keep their bytes): `v_s0`, `avg_q`, `td_err`, `soft_opc`, then
the optional groups, each written whole or not at all. `from_json` reads what
`to_json` writes. No TensorFlow: only the standard library.
"""

import copy
import dataclasses
from typing import Any, Dict, List, Mapping, Optional, Sequence


@dataclasses.dataclass(frozen=True)
class SoftOPC:
  """Soft OPC at one success threshold (an episode return percentile).

  Attributes:
    threshold: an episode is successful when its return is strictly above it.
    value: Soft OPC (`agents.statistics.soft_opc_from_sums`), NaN when no
      episode is successful.
  """
  threshold: float
  value: float


@dataclasses.dataclass(frozen=True)
class Replicates:
  """FQE's V(s0) over its bootstrap replicates (`fqe.bootstrap.estimate`).

  The field names are the JSON keys. With one replicate (the FQE screen)
  there is no spread: `v_s0_std` and `v_s0_ci` are None.

  Attributes:
    v_s0_std: the replicates' standard deviation.
    v_s0_ci: [low, high], the normal interval at `confidence`.
    confidence: the interval's coverage.
    v_s0_replicates: [R] each replicate's V(s0).
    num_replicates: R.
  """
  v_s0_std: Optional[float]
  v_s0_ci: Optional[List[float]]
  confidence: float
  v_s0_replicates: List[float]
  num_replicates: int


@dataclasses.dataclass(frozen=True)
class FitLength:
  """How long an FQE fit ran (the JSON keys).

  Attributes:
    fqe_steps: the updates its critics took (the convergence step when the
      rule stopped it).
    converged: whether the convergence rule stopped it before the cap (None
      when the config does not converge).
  """
  fqe_steps: int
  converged: Optional[bool]


@dataclasses.dataclass(frozen=True)
class BootstrapFit:
  """What a candidate's bootstrap FQE lends its screen statistics, besides
  its spread (`agents.fqe.bootstrap.with_bootstrap`; the JSON keys)."""
  v_s0_bootstrap_mean: Optional[float]
  bootstrap_fqe_steps: Optional[int]
  bootstrap_converged: Optional[bool]


@dataclasses.dataclass(frozen=True)
class ModelMembers:
  """The dynamics ensemble's members (`agents.dynamics.rollout`; the JSON keys).

  Attributes:
    v_s0_std: the members' standard deviation (their epistemic spread).
    member_v_s0: [E] each member's V(s0).
    horizon: rollout steps.
    num_starts: start states.
    rollout_noise: the share of the members' predicted spread the rollouts
      sampled (None: recorded before it was, when they sampled all of it).
  """
  v_s0_std: float
  member_v_s0: List[float]
  horizon: int
  num_starts: int
  rollout_noise: Optional[float] = None


# The optional groups, in their JSON order after the four statistics:
# (attribute, record type, the JSON key that marks it present).
_GROUPS = (('replicates', Replicates, 'num_replicates'),
           ('fit', FitLength, 'fqe_steps'),
           ('bootstrap', BootstrapFit, 'v_s0_bootstrap_mean'),
           ('model', ModelMembers, 'member_v_s0'))


def _group_keys(group_type) -> List[str]:
  return [f.name for f in dataclasses.fields(group_type)]


def _optional_keys(group_type) -> List[str]:
  """A group's keys with a default: added later, absent from older rows."""
  return [f.name for f in dataclasses.fields(group_type)
          if f.default is not dataclasses.MISSING]


@dataclasses.dataclass(frozen=True)
class CriticStatistics:
  """One critic's statistics of one policy (paper 2.1, Appendix B).

  Attributes:
    v_s0: the estimated V(s0); FQE's with replicates is their mean (at a
      converged fit, the window mean the rule judged).
    avg_q: mean Q(s, pi_e(s)) over the dataset's states; None where not
      computed (FQE's checks between full evaluations, the model).
    td_err: mean squared TD error; None where not computed.
    soft_opc: {'p50': SoftOPC, ...} in threshold order; None where not
      computed.
    replicates: FQE's replicates' V(s0) (every FQE statistics has it).
    v_s0_final_critic: a converged fit's final critic's own V(s0).
    bellman_residual: FQE's Bellman residual at its check.
    fit: an FQE result's length (the last point of its curve).
    bootstrap: what a candidate's bootstrap lent its screen statistics.
    model: the dynamics model's members.
  """
  v_s0: float
  avg_q: Optional[float] = None
  td_err: Optional[float] = None
  soft_opc: Optional[Mapping[str, SoftOPC]] = None
  replicates: Optional[Replicates] = None
  v_s0_final_critic: Optional[float] = None
  bellman_residual: Optional[float] = None
  fit: Optional[FitLength] = None
  bootstrap: Optional[BootstrapFit] = None
  model: Optional[ModelMembers] = None

  def __post_init__(self):
    if self.replicates is not None and self.model is not None:
      raise ValueError('A critic\'s statistics hold either FQE replicates or '
                       'model members, not both (both give v_s0_std).')

  @property
  def v_s0_std(self) -> Optional[float]:
    """The spread of V(s0): the replicates' or the model members'."""
    for group in (self.replicates, self.model):
      if group is not None:
        return group.v_s0_std
    return None

  @property
  def fqe_steps(self) -> Optional[int]:
    return None if self.fit is None else self.fit.fqe_steps

  @property
  def converged(self) -> Optional[bool]:
    return None if self.fit is None else self.fit.converged

  def replace(self, **changes) -> 'CriticStatistics':
    """A copy with `changes` (a record is never changed in place)."""
    return dataclasses.replace(self, **changes)

  def to_json(self) -> Dict[str, Any]:
    """The stored dict (results.sqlite's row, report.json's `statistics`)."""
    out: Dict[str, Any] = {'v_s0': self.v_s0}
    for key in ('avg_q', 'td_err'):
      if getattr(self, key) is not None:
        out[key] = getattr(self, key)
    if self.soft_opc is not None:
      out['soft_opc'] = {key: {'threshold': entry.threshold,
                               'value': entry.value}
                         for key, entry in self.soft_opc.items()}
    if self.replicates is not None:
      out.update(_group_json(self.replicates))
    for key in ('v_s0_final_critic', 'bellman_residual'):
      if getattr(self, key) is not None:
        out[key] = getattr(self, key)
    for name in ('fit', 'bootstrap', 'model'):
      group = getattr(self, name)
      if group is not None:
        out.update(_group_json(group))
    return out

  @classmethod
  def from_json(cls, obj: Mapping[str, Any]) -> 'CriticStatistics':
    """The record of a dict `to_json` wrote.

    A group is present when its marking key is (`_GROUPS`: the model's
    `member_v_s0` tells its `v_s0_std` from the replicates').

    Raises:
      KeyError: `v_s0` or a key of a present group is missing.
      ValueError: it holds a key no field reads.
    """
    obj = copy.deepcopy(dict(obj))
    known = {'v_s0', 'avg_q', 'td_err', 'soft_opc', 'v_s0_final_critic',
             'bellman_residual'}
    groups = {}
    for name, group_type, marker in _GROUPS:
      keys = _group_keys(group_type)
      optional = _optional_keys(group_type)
      if marker in obj:
        groups[name] = group_type(**{key: obj[key] for key in keys
                                     if key in obj or key not in optional})
        known.update(keys)
    unknown = sorted(set(obj) - known)
    if unknown:
      raise ValueError(f'Statistics keys {unknown} belong to no field of '
                       'CriticStatistics; add the field, or store them apart.')
    soft = obj.get('soft_opc')
    return cls(
        v_s0=obj['v_s0'], avg_q=obj.get('avg_q'), td_err=obj.get('td_err'),
        soft_opc=None if soft is None else {
            key: SoftOPC(threshold=entry['threshold'], value=entry['value'])
            for key, entry in soft.items()},
        v_s0_final_critic=obj.get('v_s0_final_critic'),
        bellman_residual=obj.get('bellman_residual'), **groups)


def _group_json(group) -> Dict[str, Any]:
  """The group's keys; an optional one only when set."""
  optional = _optional_keys(type(group))
  return {f.name: copy.deepcopy(getattr(group, f.name))
          for f in dataclasses.fields(group)
          if f.name not in optional or getattr(group, f.name) is not None}


@dataclasses.dataclass(frozen=True)
class CurvePoint:
  """One point of an FQE curve: the statistics after `fqe_steps` updates."""
  fqe_steps: int
  statistics: CriticStatistics

  def to_json(self) -> Dict[str, Any]:
    """{'fqe_steps', 'statistics'} (fqe.json's curve)."""
    return {'fqe_steps': self.fqe_steps,
            'statistics': self.statistics.to_json()}


def curve_json(curve: Sequence[CurvePoint]) -> List[Dict[str, Any]]:
  """A curve's JSON, point by point."""
  return [point.to_json() for point in curve]
