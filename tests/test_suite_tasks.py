"""Any dm_control suite task, outside the catalogue, through every command.

`reacher_easy` is in no RL Unplugged release and not in offline/specs.py's
catalogue: its spec is read off the environment. The test makes its dataset
with `ohs-make-dataset`, checks it with `ohs-dataset-info`, runs `ohs-sweep`
on a small grid (local_mp: a Reverb server, learners, FQE, dm_control ground
truth) and `ohs-fqe` on a policy the sweep trained, as a user would.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from offline import observations
from offline import specs
from tests import sweep_fixtures

pytestmark = pytest.mark.slow

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASK = 'reacher_easy'
_GRID = {
    'algorithms': {'bc': {}, 'd4pg': {}},
    'snapshot_steps': [10],
    'shared': {'hidden_size': [16], 'batch_size': [16]},
    'fqe': {'hidden_size': 16, 'num_steps': 40, 'batch_size': 16},
    'gt_episodes': 2, 'time_limit': 0.2,
    'bootstrap_candidates': 1, 'bootstrap_replicates': 2,
    'model': sweep_fixtures.TINY_MODEL,
}


def _cli(name, *args, expect=0, timeout=900):
  bin_dir = os.path.dirname(sys.executable)
  done = subprocess.run([os.path.join(bin_dir, name), *args],
                        capture_output=True, text=True, timeout=timeout,
                        cwd=_ROOT, check=False)
  assert done.returncode == expect, (name, done.stderr[-3000:])
  return done


def test_the_spec_is_read_off_the_environment():
  # After offline (common.quiet picks MUJOCO_GL): no GLFW warning.
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  assert TASK not in specs.TASKS
  spec = specs.task_spec(TASK)
  env = suite.load('reacher', 'easy')
  want = {k: v.shape or (1,) for k, v in env.observation_spec().items()}
  assert dict(spec.observation_shapes) == want
  assert spec.action_size == env.action_spec().shape[0] == 2
  assert (spec.domain, spec.task, spec.family) == ('reacher', 'easy', 'suite')
  names = specs.all_task_names()
  assert TASK in names and 'cartpole_swingup' in names
  assert len(names) == len(set(names)) >= len(suite.ALL_TASKS)
  with pytest.raises(specs.UnknownTaskError, match='--list_tasks'):
    specs.task_spec('reacher_impossible')


def test_every_command_runs_on_a_suite_task_outside_the_catalogue(tmp_path):
  data, work = str(tmp_path / 'data'), str(tmp_path / 'work')
  _cli('ohs-make-dataset', f'--task={TASK}', '--behaviour=random',
       '--episodes=3', '--runs=1', '--time_limit=0.5', f'--output={data}',
       '--noprogress')
  info = json.loads(_cli('ohs-dataset-info', f'--dataset={data}',
                         f'--task={TASK}').stdout)
  assert (info['episodes'], info['transitions']) == (3, 3 * 25)
  assert info['observation_keys'] == {'position': [2], 'to_target': [2],
                                      'velocity': [2]}
  assert info['action_shape'] == [2]
  listed = _cli('ohs-dataset-info', '--list_tasks').stdout.split()
  assert TASK in listed
  bad = _cli('ohs-dataset-info', f'--dataset={data}', '--task=reacher_hard2',
             expect=2)
  assert 'ohs-dataset-info --list_tasks lists them all' in bad.stderr

  grid = tmp_path / 'grid.json'
  grid.write_text(json.dumps(_GRID))
  _cli('ohs-sweep', f'--task={TASK}', f'--dataset={data}',
       f'--workdir={work}', f'--grid={grid}')
  with open(os.path.join(work, 'report', 'report.json')) as f:
    report = json.load(f)
  policies = report['policies']
  assert len(policies) == 2
  for p in policies:
    assert p['gt_episodes'] == 2 and np.isfinite(p['actual_value'])
    assert np.isfinite(p['statistics']['ope']['v_s0'])
    assert 0.0 < p['data_distance'] < 2 * np.sqrt(2)  # in [-1, 1]^2
  assert report['recommendation']['policy']['policy_id'] in {
      p['policy_id'] for p in policies}

  fqe = json.loads(_cli(
      'ohs-fqe', f'--task={TASK}', f'--dataset={data}',
      f'--policy={os.path.join(work, policies[0]["path"])}',
      f'--output={tmp_path / "fqe"}', '--num_steps=20',
      '--hidden_size=16').stdout)
  assert np.isfinite(fqe['v_s0']) and fqe['fqe_steps'] == 20


def test_an_int_observation_size_is_the_state_tasks_spec():
  spec = observations.flat_observation_spec(5)
  assert (spec.shape, spec.dtype, spec.name) == ((5,), np.float32,
                                                 'observation')
  cartpole = specs.task_spec('cartpole_swingup').observation_spec()
  assert observations.flat_observation_spec(cartpole) is cartpole
  assert observations.flat_observation_spec(
      int(cartpole.shape[0])) == cartpole
