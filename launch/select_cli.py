"""`ohs-select`: active offline policy selection (A-OPS) with a small online budget.

Replay, for research (prints one JSON object of regret against budget):
  ohs-select --replay=FILE.npz --repetitions=100 --budget=200 --subset=50
  ohs-select --workdir=WD ...          the sweep's stored ground-truth returns
FILE.npz holds returns [P, M] (M discounted returns per policy), ope [P] (any
OPE estimate) and actions [S, P, A] (each policy's action on S shared
states; without it only gp_no_kernel, uniform and ope run). Each repetition
draws --subset policies and gives each episode one of the chosen policy's
stored returns at random. Output: {"budget": [0..N], "strategies": {NAME:
{"mean_regret", "median_regret", ...}}}, raw regret = best true mean minus
the pick's true mean (true mean: the mean of all M returns).

Export a sweep to that format:
  ohs-select --workdir=WD --export=FILE.npz

Live (real dm_control episodes, recorded in WD/results.sqlite; rerun with a
larger N to go on, nothing is spent twice):
  ohs-select --workdir=WD --online_episodes=N
prints the pick, its posterior mean and where the episodes went (and its
regret when the sweep has ground truth).
"""

import json
import os
import sys

from absl import flags

from common import cli

_REPLAY = flags.DEFINE_string(
    'replay', None, 'A replay .npz (returns [P, M], ope [P], actions '
    '[S, P, A]) to replay selection on.')
_WORKDIR = flags.DEFINE_string(
    'workdir', None, 'A sweep\'s workdir: replay on its stored returns, '
    '--export them, or spend --online_episodes live.')
_EXPORT = flags.DEFINE_string(
    'export', None, 'With --workdir: write its policies as a replay .npz '
    'here and exit.')
_ONLINE = flags.DEFINE_integer(
    'online_episodes', None, 'With --workdir: run live, up to this many '
    'online episodes in total (those already recorded count).')
_REPETITIONS = flags.DEFINE_integer('repetitions', 100,
                                    'Replay: repetitions (seeds).')
_BUDGET = flags.DEFINE_integer('budget', 200,
                               'Replay: online episodes per repetition.')
_SUBSET = flags.DEFINE_integer(
    'subset', 50, 'Replay: policies drawn per repetition (0: all).')
_SEED = flags.DEFINE_integer('seed', 0, 'Replay: base seed.')
_STRATEGIES = flags.DEFINE_list(
    'strategies', None, 'Replay: which of a_ops, gp_no_kernel, gp_uniform, '
    'uniform, ope (default: all the file supports).')
_UCB_BETA = flags.DEFINE_float(
    'ucb_beta', 2.0, 'UCB exploration weight: mean + beta * std.')
_NETWORK = flags.DEFINE_enum(
    'network', 'auto', ['auto', 'private', 'host'],
    'Live: as ohs-sweep\'s --network (launch/netns.py): auto runs the nodes '
    'in a private network namespace when the kernel allows it.')
_NEW_SELECTION = flags.DEFINE_bool(
    'new_selection', False, 'Live: discard the online episodes recorded in '
    'the workdir and start over.')

FLAGS = flags.FLAGS


def _check_flags():
  if bool(_REPLAY.value) == bool(_WORKDIR.value):
    raise ValueError('Give exactly one of --replay=FILE.npz and --workdir=WD; '
                     'run with --help for the modes.')
  if _REPLAY.value and (_EXPORT.value or _ONLINE.value is not None):
    raise ValueError('--export and --online_episodes need --workdir, not '
                     '--replay.')
  if _EXPORT.value and _ONLINE.value is not None:
    raise ValueError('Give --export or --online_episodes, not both.')
  if _ONLINE.value is not None and _ONLINE.value < 1:
    raise ValueError(f'--online_episodes={_ONLINE.value} must be at least 1.')
  if _SUBSET.value < 0:
    raise ValueError(f'--subset={_SUBSET.value} must be 0 (all) or more.')


def _gp_config():
  from evaluation.active import aops as active_selection  # pylint: disable=g-import-not-at-top
  return active_selection.GPConfig(ucb_beta=_UCB_BETA.value)


def _replay(policy_set):
  from evaluation.active import replay as selection_replay  # pylint: disable=g-import-not-at-top
  regrets = selection_replay.replay(
      policy_set, budget=_BUDGET.value, repetitions=_REPETITIONS.value,
      subset=_SUBSET.value or None, seed=_SEED.value,
      strategies=_STRATEGIES.value, config=_gp_config())
  out = selection_replay.summarise(regrets)
  out.update(policies=policy_set.num_policies,
             returns_per_policy=int(policy_set.returns.shape[1]),
             repetitions=_REPETITIONS.value,
             subset=min(_SUBSET.value or policy_set.num_policies,
                        policy_set.num_policies),
             seed=_SEED.value)
  return out


def _live(workdir, policies):
  # pylint: disable=g-import-not-at-top
  import launchpad as lp
  from launch import lp_utils
  from launch import select_program
  # pylint: enable=g-import-not-at-top
  config = select_program.LiveConfig(
      workdir=workdir, online_episodes=_ONLINE.value,
      ucb_beta=_UCB_BETA.value, new_selection=_NEW_SELECTION.value)
  policies.actions(workdir)  # Computed and cached once, before any node.
  log_dir = os.path.join(workdir, 'logs', 'select')
  lp_utils.set_logging_dir(log_dir)
  program = select_program.make_program(
      config, policies.task, policies.discount, policies.time_limit)
  launch_type = (FLAGS.lp_launch_type if 'lp_launch_type' in FLAGS and
                 FLAGS['lp_launch_type'].present else 'local_mp')
  print(f'ohs-select: up to {config.online_episodes} online episodes over '
        f'{len(policies.policy_ids)} policies; node logs in {log_dir}',
        file=sys.stderr)
  # Launchpad's messages go to the log directory unless --verbose, so stdout
  # holds the JSON only.
  with lp_utils.launcher_messages(log_dir):
    manager = lp.launch(program, launch_type=launch_type,
                        terminal='output_to_files')
    manager.wait()
  from launch import select_data  # pylint: disable=g-import-not-at-top
  store = select_data.open_store(workdir)
  return select_program.live_summary(
      workdir, select_data.workdir_policies(store), store.online_episodes(),
      _UCB_BETA.value)


def main(argv):
  del argv
  _check_flags()
  # pylint: disable=g-import-not-at-top
  from evaluation.active import replay as selection_replay
  from launch import select_data
  # pylint: enable=g-import-not-at-top
  if _REPLAY.value:
    out = _replay(selection_replay.load_replay_file(_REPLAY.value))
  else:
    workdir = _WORKDIR.value
    policies = select_data.workdir_policies(select_data.open_store(workdir))
    if _ONLINE.value is not None:
      out = _live(workdir, policies)
    else:
      policy_set = select_data.replay_policy_set(workdir, policies)
      if _EXPORT.value:
        path = selection_replay.save_replay_file(_EXPORT.value, policy_set)
        print(f'ohs-select: wrote {policy_set.num_policies} policies '
              f'({policy_set.returns.shape[1]} returns each) to {path}',
              file=sys.stderr)
        return 0
      out = _replay(policy_set)
  print(json.dumps(out, allow_nan=False))
  return 0


def run():
  if any(arg.startswith('--online_episodes') for arg in sys.argv):
    # Live mode: its Courier servers answer on loopback only (re-executes the
    # command in a private network namespace before any thread starts), and
    # Launchpad defines --lp_launch_type (default here local_mp).
    # pylint: disable=g-import-not-at-top
    from launch import netns
    netns.isolate_or_explain('launch.select_cli', sys.argv, 'ohs-select')
    import launchpad  # pylint: disable=unused-import
    # pylint: enable=g-import-not-at-top
  cli.run_main(main)


if __name__ == '__main__':
  run()
