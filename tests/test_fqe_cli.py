"""ohs-fqe: FQE of a saved snapshot, one JSON object, exit 2 on bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from agents import networks
from agents import snapshots
from offline import rlu_format
import fake_episodes  # tests/fake_episodes.py

TASK = 'cartpole_swingup'


@pytest.fixture(scope='module')
def files(tmp_path_factory):
  root = tmp_path_factory.mktemp('fqe_cli')
  rng = np.random.default_rng(0)
  data = str(root / 'data')
  rlu_format.write_shards(
      data, [fake_episodes.random_episode(rng, 20) for _ in range(4)])
  support = networks.value_support((0.0, 1.0), 0.99)

  def snapshot(name, observation_size, task=TASK):
    policy, critic = networks.make_networks(
        'deterministic', observation_size, 1, 8, 1, support)
    meta = dict(task=task, algorithm='d4pg', hparams={}, learner_steps=0,
                observation_size=observation_size, action_size=1,
                discount=0.99, cell_id='c0')
    return snapshots.save_snapshot(str(root / name), policy, critic, meta)

  return dict(data=data, policy=snapshot('good', 5),
              wrong_size=snapshot('wrong', 7), root=root)


def _run(*args):
  env = dict(os.environ, PYTHONPATH=os.getcwd())
  # As a user runs it: TensorFlow imported first in this process set its own
  # log level, which would otherwise override the CLI's quiet default.
  env.pop('TF_CPP_MIN_LOG_LEVEL', None)
  return subprocess.run(
      [sys.executable, '-m', 'agents.fqe.cli', *args], capture_output=True,
      text=True, env=env, timeout=300, check=False)


@pytest.mark.heavy
def test_prints_the_statistics_and_saves_the_critic(files):
  out = files['root'] / 'out'
  proc = _run(f'--policy={files["policy"]}', f'--dataset={files["data"]}',
              f'--output={out}', '--num_steps=40', '--hidden_size=16',
              '--batch_size=32', '--eval_every=20')
  assert proc.returncode == 0, proc.stderr
  assert 'FQE: 100%' in proc.stderr and '40/40' in proc.stderr  # progress
  report = json.loads(proc.stdout)
  assert {'v_s0', 'soft_opc', 'avg_q', 'td_err'} <= set(report)
  assert report['fqe_steps'] == 40 and np.isfinite(report['v_s0'])
  assert set(report['soft_opc']) == {'p50', 'p75', 'p90'}
  critic_tf, _ = snapshots.load_critic(str(out / snapshots.FQE_CRITIC_DIR))
  obs = np.zeros([2, 5], np.float32)
  assert critic_tf(obs, np.zeros([2, 1], np.float32)).shape == (2,)
  record = json.loads((out / 'fqe.json').read_text())
  assert [p['fqe_steps'] for p in record['curve']] == [20, 40]
  assert record['statistics']['v_s0'] == pytest.approx(report['v_s0'])


@pytest.mark.parametrize('case, message', [
    ('missing', 'not a complete policy snapshot'),
    ('wrong_size', 'observation size 7 but the dataset has 5'),
])
def test_bad_input_is_one_sentence_and_exit_2(files, case, message):
  policy = files['root'] / 'nowhere' if case == 'missing' else files[case]
  proc = _run(f'--policy={policy}', f'--dataset={files["data"]}',
              '--num_steps=10')
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith('error: ')
  assert message in lines[0]
  assert 'Traceback' not in proc.stderr and not proc.stdout
