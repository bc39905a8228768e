"""The sweep as one Launchpad program, readable top to bottom as the system.

  dataset files --> [dataset_loader] --> [dataset: ReverbNode]
        |                                      |
        |                                      +--samples--> [learner] x L
        |                                                        | snapshots
        |                  WORKDIR/policies/<id>/ <--------------+
        |                     |                 |
        +--transitions--> [fqe] x F         [actor] x A --> dm_control
        |                     \                /
        +--transitions--> [model] --------+   /
                                   \      v  v
                       [coordinator] --> results.sqlite --> report/

The model node (state tasks) fits one ensemble of dynamics models to the
dataset while the learners train, keeps it in WORKDIR/model, and rolls out
each snapshot in it: the model-based V(s0), a second estimator beside FQE.

With --policies (policies trained elsewhere, `agents.external`) there is
nothing to train: the program has no learners, no Reverb server and no loader,
and the coordinator queues FQE and ground truth of each policy at once.

Every edge is an argument of the node it enters: a Reverb or Courier handle,
or a typed settings object (`nodes.WorkerSettings`, `nodes.DatasetFiles`).
The learners sample the dataset from Reverb; FQE reads the same files itself
(it needs every transition and the episode boundaries for the statistics, in
memory; see offline/reverb_dataset.py for why fetching once beats streaming).
"""

import dataclasses
import os
from typing import Any, Dict, Optional

import launchpad as lp

from launch import coordinator as coordinator_lib
from launch import grids
from launch import nodes
from offline import reverb_dataset


@dataclasses.dataclass(frozen=True)
class SweepConfig:
  """Everything a sweep needs; `make_program` hands each node its part.

  Attributes:
    task: RL Unplugged task name.
    dataset_path: directory of the dataset's shards.
    grid: the hyperparameter grid.
    workdir: where results, policies, checkpoints, logs and the report go.
    num_learners, num_fqe, num_actors: worker group sizes.
    threads_per_worker: TF intra-op threads of each worker.
    gt_episodes: ground-truth episodes per policy (None: the grid's).
    lease_seconds: heartbeat-less time after which a task is handed out again
      (workers renew their leases every lease_seconds / 4, at most every 10 s).
    fqe_batch_size: policies per vectorised FQE task (None: the task's
      default, `coordinator.default_fqe_batch_size`).
    new_run: discard a different run found in the workdir.
    seed: base seed of the learners.
    policies_dir: policies trained elsewhere (`agents.external`), one
      SavedModel per subdirectory, evaluated instead of training the grid's
      cells (the grid then gives FQE, ground truth and the bootstrap only).
    model_ope: fit the dataset's dynamics ensemble and roll every policy
      out in it (`agents.dynamics`); state tasks only, so off on pixel tasks
      whatever it says.
    evaluation_niceness: how much lower the FQE and actor processes' CPU
      priority is than the learners' (Linux niceness; 0: the same). The
      learners then train at their own speed while evaluation takes the
      cycles they leave; the work done is the same, so the policies are too.
      Only for launch types that give every node its own process
      (`local_mp`); under `test_mt` it would renice the whole test process.
  """
  task: str
  dataset_path: str
  grid: grids.Grid
  workdir: str
  num_learners: int = 1
  num_fqe: int = 1
  num_actors: int = 1
  threads_per_worker: int = 1
  gt_episodes: Optional[int] = None
  lease_seconds: float = 120.0
  fqe_batch_size: Optional[int] = None
  new_run: bool = False
  seed: int = 0
  evaluation_niceness: int = 0
  policies_dir: Optional[str] = None
  model_ope: bool = True

  def __post_init__(self):
    if self.fqe_batch_size is None:
      object.__setattr__(self, 'fqe_batch_size',
                         coordinator_lib.default_fqe_batch_size(self.task))
    if self.policies_dir and self.grid.cells:  # they replace the grid's
      object.__setattr__(self, 'grid',
                         dataclasses.replace(self.grid, cells=()))

  @property
  def num_policies(self) -> int:
    """The grid's snapshots, or the policies --policies brings."""
    from agents import external  # pylint: disable=g-import-not-at-top
    return (self.grid.num_policies +
            len(external.policy_names(self.policies_dir)))

  @property
  def model_config(self) -> Optional[Dict[str, Any]]:
    """The DynamicsConfig JSON of the model node, None without one."""
    # pylint: disable=g-import-not-at-top
    from agents.dynamics import config as dynamics_config
    from offline import specs
    # pylint: enable=g-import-not-at-top
    if not self.model_ope or specs.task_spec(self.task).has_images:
      return None
    return dynamics_config.DynamicsConfig(**{
        **self.grid.model_dict, 'discount': self.grid.discount,
        'seed': self.seed}).to_json()

  def run_config(self, dataset_summary: Dict[str, Any]) -> Dict[str, Any]:
    """The JSON config stored in results.sqlite; a restart must match it."""
    from agents import external  # pylint: disable=g-import-not-at-top
    return {
        'task': self.task,
        'dataset': {'path': os.path.abspath(self.dataset_path),
                    'summary': dataset_summary},
        'grid': self.grid.to_json(),
        'discount': self.grid.discount,
        'gt_episodes': (self.grid.gt_episodes if self.gt_episodes is None
                        else self.gt_episodes),
        'time_limit': self.grid.time_limit,
        'fqe': self.grid.fqe_dict,
        'seed': self.seed,
        'workdir': os.path.abspath(self.workdir),
        **({'policies': {
            'source': os.path.abspath(self.policies_dir),
            'ids': list(external.policy_names(self.policies_dir))}}
           if self.policies_dir else {}),
    }


def import_external_policies(config: SweepConfig, dataset) -> None:
  """Writes --policies' SavedModels as snapshots in WORKDIR/policies.

  Each is checked against the task and tried on the dataset's fixed state
  sample first (`agents.external.import_policy`), so a policy that does not
  fit is refused before any node starts; a resumed sweep keeps the ones
  imported before. Nothing to do without `config.policies_dir`.

  Raises:
    agents.external.ExternalPolicyError: a policy does not fit.
  """
  if not config.policies_dir:
    return
  # pylint: disable=g-import-not-at-top
  from agents import external
  from evaluation import policy_kernel
  # pylint: enable=g-import-not-at-top
  external.import_policies(
      config.policies_dir, config.task,
      os.path.join(config.workdir, 'policies'),
      policy_kernel.sample_states(dataset.transitions.observation))


def make_program(config: SweepConfig, dataset,
                 stop_program: bool = True) -> lp.Program:
  """Builds the sweep program.

  Args:
    config: the sweep.
    dataset: the validated offline.dataset.OfflineDataset (its size sizes the
      Reverb tables; the loader and FQE nodes read its files again).
    stop_program: the coordinator calls lp.stop() at the end (off in tests).

  Returns:
    The program, for lp.launch.
  """
  program = lp.Program('ohs_sweep')
  run_config = config.run_config(dataset.summary())
  settings = dataclasses.replace(
      nodes.WorkerSettings.from_run_config(run_config),
      data_mode='local' if reverb_dataset.fits_one_item(dataset) else 'stream')
  files = nodes.DatasetFiles(path=dataset.path, task=dataset.task)
  heartbeat_seconds = min(10.0, config.lease_seconds / 4)

  # Only learners sample from Reverb: policies trained elsewhere
  # (--policies) need neither the server nor its loader.
  if config.grid.cells:
    with program.group('dataset'):
      dataset_server = program.add_node(
          lp.ReverbNode(reverb_dataset.make_tables_fn(dataset)))

    with program.group('dataset_loader'):
      program.add_node(lp.CourierNode(
          reverb_dataset.DatasetLoader, dataset_server, files.path, files.task,
          transitions=settings.data_mode == 'stream'))

  with program.group('coordinator'):
    coordinator = program.add_node(lp.CourierNode(
        coordinator_lib.Coordinator, workdir=config.workdir,
        config=run_config, lease_seconds=config.lease_seconds,
        fqe_batch_size=config.fqe_batch_size,
        new_run=config.new_run,
        stop_program=stop_program,
        model_config=config.model_config,
        model_batch_size=config.fqe_batch_size,
        dataset_values={'mean_discounted_return': float(
            dataset.discounted_returns(config.grid.discount).mean())}))

  if config.grid.cells:
    with program.group('learner'):
      for i in range(config.num_learners):
        program.add_node(lp.CourierNode(
            nodes.LearnerWorker, coordinator, dataset_server, settings,
            index=i, threads=config.threads_per_worker,
            heartbeat_seconds=heartbeat_seconds))

  with program.group('fqe'):
    for i in range(config.num_fqe):
      program.add_node(lp.CourierNode(
          nodes.FQEWorker, coordinator, files, settings, index=i,
          threads=config.threads_per_worker,
          heartbeat_seconds=heartbeat_seconds,
          batch_size=config.fqe_batch_size,
          niceness=config.evaluation_niceness))

  if config.model_config is not None:
    with program.group('model'):
      program.add_node(lp.CourierNode(
          nodes.ModelWorker, coordinator, files, settings,
          threads=config.threads_per_worker,
          heartbeat_seconds=heartbeat_seconds,
          batch_size=config.fqe_batch_size,
          niceness=config.evaluation_niceness))

  with program.group('actor'):
    for i in range(config.num_actors):
      program.add_node(lp.CourierNode(
          nodes.ActorWorker, coordinator, settings, index=i,
          threads=config.threads_per_worker,
          heartbeat_seconds=heartbeat_seconds,
          niceness=config.evaluation_niceness))

  return program
