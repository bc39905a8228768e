"""Ground truth on every task: the fast path equals fresh wrapped envs."""

import numpy as np
import pytest

from evaluation import ground_truth
from offline import environments
from offline import specs


@pytest.mark.parametrize('task', sorted(specs.STATE_TASKS))
def test_fast_path_equals_fresh_wrapped_environments(task):
  spec = specs.task_spec(task)
  batches = []

  def policy(observations):
    batches.append(observations.copy())
    return np.sin(3.0 * observations[:, :spec.action_size] + 0.3)

  time_limit = 0.2  # 5 to 20 steps, depending on the task's control step.
  kwargs = dict(num_episodes=3, num_envs=2, discount=0.9,
                time_limit=time_limit)
  fast = ground_truth.ground_truth_return(policy, task, **kwargs)
  # One freshly built, acme-wrapped environment per episode (seed + i).
  fresh = ground_truth.ground_truth_return(
      policy, task, environment_factory=lambda s: environments.make_environment(
          task, s, time_limit), **kwargs)
  np.testing.assert_array_equal(fast.discounted_returns,
                                fresh.discounted_returns)
  np.testing.assert_array_equal(fast.undiscounted_returns,
                                fresh.undiscounted_returns)
  np.testing.assert_array_equal(fast.episode_lengths, fresh.episode_lengths)
  assert fast.episode_lengths[0] >= 5
  # Seeds matter: episodes 0 and 1 start from different states.
  assert batches[0].shape == (2, spec.observation_size)
  assert not np.array_equal(batches[0][0], batches[0][1])


def test_pixel_task_renders_the_state_task_s_episodes():
  """cartpole from pixels is cartpole: the same seeds give the same returns.

  An open-loop policy (actions from the step count only) gets bit-for-bit the
  state task's returns, while it is called with uint8 [M, 64, 64, 3] frames
  that change from step to step.
  """
  calls = {'frames': []}

  def open_loop(step_counter):
    def policy(observations):
      step_counter[0] += 1
      batch = len(tree_first(observations))
      return np.full((batch, 1), np.sin(0.1 * step_counter[0]), np.float32)
    return policy

  def tree_first(observations):
    if isinstance(observations, dict):
      calls['frames'].append(observations['pixels'][0].copy())
      assert observations['pixels'].dtype == np.uint8
      assert observations['pixels'].shape[1:] == (64, 64, 3)
      return observations['pixels']
    return observations

  kwargs = dict(num_episodes=2, num_envs=2, discount=0.9, time_limit=0.3)
  pixels = ground_truth.ground_truth_return(
      open_loop([0]), 'cartpole_swingup_pixels', **kwargs)
  state = ground_truth.ground_truth_return(
      open_loop([0]), 'cartpole_swingup', **kwargs)
  np.testing.assert_array_equal(pixels.discounted_returns,
                                state.discounted_returns)
  assert pixels.episode_lengths.tolist() == [30, 30]
  # The frames follow the cart: the first and the last differ.
  assert np.abs(calls['frames'][0].astype(int) -
                calls['frames'][-1].astype(int)).sum() > 0


def test_pixel_ground_truth_leaves_nothing_on_stderr_at_exit():
  """Rendering contexts are freed by the run, not by dm_control's atexit
  hook (which prints an EGL traceback once EGL has gone).

  The run is in a thread, as in an actor node (Courier serves calls on
  threads): that is when dm_control's exit clean-up fails.
  """
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top
  code = (
      'import threading\n'
      'import numpy as np\n'
      'from evaluation import ground_truth\n'
      'policy = lambda o: np.zeros((len(o["pixels"]), 1), np.float32)\n'
      'out = []\n'
      'run = lambda: out.append(ground_truth.ground_truth_return(policy, '
      '"cartpole_swingup_pixels", num_episodes=4, num_envs=4, '
      'time_limit=0.2))\n'
      'thread = threading.Thread(target=run)\n'
      'thread.start()\n'
      'thread.join()\n'
      'print(out[0].num_episodes)\n')
  done = subprocess.run([sys.executable, '-c', code], capture_output=True,
                        text=True, timeout=120, check=False)
  assert done.returncode == 0, done.stderr
  assert done.stdout.strip() == '4'
  assert done.stderr == ''


@pytest.mark.heavy
@pytest.mark.parametrize('task', sorted(specs.PIXEL_TASKS))
def test_ground_truth_feeds_each_pixel_task_s_network_observation(task):
  """Every pixel task's actors hand the policy its network observation: uint8
  frames of the spec's shapes (and the flat state), and the same seeds give
  the same returns."""
  spec = specs.task_spec(task)
  want = {k: (s.shape, s.dtype) for k, s in spec.observation_spec().items()}
  seen = []

  def policy(observations):
    seen.append({k: (v.shape[1:], v.dtype) for k, v in observations.items()})
    first = next(iter(observations.values()))
    # Actions that depend on the frames, so the returns depend on them too.
    level = np.mean([np.asarray(observations[k], np.float32).mean(
        axis=(1, 2, 3)) / 255. for k in spec.image_keys], axis=0)
    return np.tile(np.sin(7. * level)[:, None],
                   (1, spec.action_size)).astype(np.float32)[:len(first)]

  kwargs = dict(num_episodes=2, num_envs=2, discount=0.9, time_limit=0.2)
  first = ground_truth.ground_truth_return(policy, task, **kwargs)
  again = ground_truth.ground_truth_return(policy, task, **kwargs)
  assert all(s == want for s in seen)
  np.testing.assert_array_equal(first.discounted_returns,
                                again.discounted_returns)
  assert np.all(first.episode_lengths > 0)
