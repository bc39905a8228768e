"""CriticStatistics: the stored dict, key for key and in order, and back."""

import dataclasses
import json

import numpy as np
import pytest

from agents import critic_statistics as cs
from agents import statistics
from agents.fqe import bootstrap


def _soft(*values):
  return {f'p{p}': cs.SoftOPC(threshold=float(p) / 10, value=v)
          for p, v in zip((50, 75, 90), values)}


def _screen():
  """FQE's screen of one policy: one replicate, at the cap, no rule."""
  return cs.CriticStatistics(
      v_s0=9.0, avg_q=8.0, td_err=0.25, soft_opc=_soft(1.0, 0.5, float('nan')),
      replicates=cs.Replicates(v_s0_std=None, v_s0_ci=None, confidence=0.9,
                               v_s0_replicates=[9.0], num_replicates=1),
      fit=cs.FitLength(fqe_steps=200, converged=None))


def test_the_screens_json_is_todays_dict_in_todays_order():
  want = {'v_s0': 9.0, 'avg_q': 8.0, 'td_err': 0.25,
          'soft_opc': {'p50': {'threshold': 5.0, 'value': 1.0},
                       'p75': {'threshold': 7.5, 'value': 0.5},
                       'p90': {'threshold': 9.0, 'value': float('nan')}},
          'v_s0_std': None, 'v_s0_ci': None, 'confidence': 0.9,
          'v_s0_replicates': [9.0], 'num_replicates': 1,
          'fqe_steps': 200, 'converged': None}
  # The stored text (results.sqlite's column) is byte for byte the same.
  assert json.dumps(_screen().to_json()) == json.dumps(want)


@pytest.mark.parametrize('record', [
    _screen(),
    # The snapshot's own critic (ORL): the four statistics alone.
    cs.CriticStatistics(v_s0=1.0, avg_q=0.9, td_err=2.081,
                        soft_opc=_soft(4.0, 1.0, 0.0)),
    # An FQE check point between full evaluations.
    cs.CriticStatistics(
        v_s0=3.0, bellman_residual=0.01, replicates=cs.Replicates(
            v_s0_std=0.5, v_s0_ci=[2.2, 3.8], confidence=0.9,
            v_s0_replicates=[2.5, 3.5], num_replicates=2)),
    # A converged fit's last point: the window mean and its final critic's.
    _screen().replace(v_s0_final_critic=9.1, bellman_residual=0.02,
                      fit=cs.FitLength(fqe_steps=3000, converged=True)),
    # A bootstrap candidate's merged statistics.
    _screen().replace(bootstrap=cs.BootstrapFit(
        v_s0_bootstrap_mean=8.5, bootstrap_fqe_steps=200,
        bootstrap_converged=None)),
    # The dynamics model's.
    cs.CriticStatistics(v_s0=2.0, model=cs.ModelMembers(
        v_s0_std=0.5, member_v_s0=[1.5, 2.5], horizon=50, num_starts=4)),
])
def test_from_json_reads_back_what_to_json_writes(record):
  obj = record.to_json()
  back = cs.CriticStatistics.from_json(json.loads(json.dumps(obj)))
  assert json.dumps(back.to_json()) == json.dumps(obj)  # order kept
  if record.soft_opc is None or not np.isnan(record.soft_opc['p90'].value):
    assert back == record


def test_the_model_and_the_replicates_each_give_v_s0_std():
  model = cs.CriticStatistics(v_s0=2.0, model=cs.ModelMembers(
      v_s0_std=0.5, member_v_s0=[1.5, 2.5], horizon=50, num_starts=4))
  assert model.v_s0_std == 0.5 and model.replicates is None
  assert _screen().v_s0_std is None and _screen().fqe_steps == 200
  with pytest.raises(ValueError, match='not both'):
    model.replace(replicates=_screen().replicates)


def test_model_rows_from_before_rollout_noise_read_and_write_unchanged():
  older = {'v_s0': 2.0, 'v_s0_std': 0.5, 'member_v_s0': [1.5, 2.5],
           'horizon': 50, 'num_starts': 4}
  record = cs.CriticStatistics.from_json(older)
  assert record.model.rollout_noise is None
  assert record.to_json() == older
  today = record.replace(model=dataclasses.replace(record.model,
                                                   rollout_noise=0.0))
  assert today.to_json() == dict(older, rollout_noise=0.0)
  assert cs.CriticStatistics.from_json(today.to_json()) == today


def test_a_key_no_field_reads_is_refused():
  with pytest.raises(ValueError, match=r"\['mystery'\]"):
    cs.CriticStatistics.from_json({'v_s0': 1.0, 'mystery': 2})
  with pytest.raises(KeyError):  # a group is stored whole
    cs.CriticStatistics.from_json({'v_s0': 1.0, 'num_replicates': 2})


def test_json_is_a_copy():
  record = _screen()
  obj = record.to_json()
  obj['v_s0_replicates'].append(1.0)
  assert record.replicates.v_s0_replicates == [9.0]


def test_the_bootstrap_keeps_todays_keys_and_order():
  members = [cs.CriticStatistics(v_s0=v, avg_q=v, td_err=0.1,
                                 soft_opc=_soft(v, v, v)) for v in (1.0, 3.0)]
  got = bootstrap.policy_statistics(members, np.array([1.5, 2.5]), 0.9)
  assert list(got.to_json()) == [
      'v_s0', 'avg_q', 'td_err', 'soft_opc', 'v_s0_std', 'v_s0_ci',
      'confidence', 'v_s0_replicates', 'num_replicates']
  assert got.v_s0 == 2.0 and got.avg_q == 2.0
  assert got.soft_opc['p75'].value == 2.0
  assert got.replicates.v_s0_std == pytest.approx(np.std([1.5, 2.5], ddof=1))


def test_compute_statistics_returns_the_record():
  # test_statistics' toy dataset, whose numbers it computes by hand.
  from tests import test_statistics  # pylint: disable=g-import-not-at-top
  toy = test_statistics._tiny_dataset()  # pylint: disable=protected-access
  got = statistics.compute_statistics(
      test_statistics.q_fn, test_statistics.policy_fn, toy, 0.9,
      soft_opc_percentiles=(25, 50))
  assert isinstance(got, cs.CriticStatistics)
  assert list(got.to_json()) == ['v_s0', 'avg_q', 'td_err', 'soft_opc']
  assert got.to_json()['soft_opc']['p50'] == pytest.approx(
      {'threshold': 1.0, 'value': 4.0})
