"""Worker nodes: learners, FQE evaluators, ground-truth actors and the model.

Each is a Courier node with a `run()` that asks the coordinator for work, does it,
reports back and asks again, until the coordinator says the sweep is done. A
background thread sends heartbeats while a task runs, so a worker that dies (even by
SIGKILL) loses its lease and its task goes to another worker.
"""

import contextlib
import dataclasses
import os
import resource
import socket
import threading
import time
import traceback
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional
from typing import Sequence, Tuple

from absl import logging

from launch import task_kinds

_IDLE_SECONDS = 1.0
_HEARTBEAT_SECONDS = 10.0


@dataclasses.dataclass(frozen=True)
class WorkerSettings:
  """What the workers need of the sweep, handed to each when it is built.

  Attributes:
    task: RL Unplugged task name.
    workdir: the sweep's directory (policies/, checkpoints/).
    discount: gamma of the critics and of the ground truth.
    seed: base seed of the learners.
    num_transitions: transitions in the dataset (the learners wait for the
      Reverb table to hold them all).
    fqe: keyword arguments of agents.fqe.FQEConfig beyond the discount.
    gt_episodes: ground-truth episodes per policy.
    time_limit: ground-truth episode length in seconds (None: the task's).
    data_mode: how learners read the Reverb dataset
      (`offline.reverb_dataset.make_iterator`): 'local' (fetch it once, then
      sample in process; reproducible) when it fits one Reverb item, else
      'stream' (every batch from the server; a pixel dataset above about 85k
      frames, whose conv learners are slower than the stream).
  """
  task: str
  workdir: str
  discount: float
  seed: int
  num_transitions: int
  fqe: Mapping[str, Any]
  gt_episodes: int
  time_limit: Optional[float]
  data_mode: str = 'local'

  @classmethod
  def from_run_config(cls, config: Mapping[str, Any]) -> 'WorkerSettings':
    """From the run config the coordinator stores (SweepConfig.run_config)."""
    return cls(task=config['task'], workdir=config['workdir'],
               discount=float(config['discount']),
               seed=int(config.get('seed', 0)),
               num_transitions=int(
                   config['dataset']['summary']['transitions']),
               fqe=dict(config.get('fqe', {})),
               gt_episodes=int(config['gt_episodes']),
               time_limit=config.get('time_limit'))


@dataclasses.dataclass(frozen=True)
class DatasetFiles:
  """The dataset on disk: FQE reads every transition and episode from it."""
  path: str
  task: str


def configure_threads(intra_op: int, inter_op: int = 1) -> None:
  """Sizes this process's TF thread pools to its share of the machine."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  try:
    tf.config.threading.set_intra_op_parallelism_threads(intra_op)
    tf.config.threading.set_inter_op_parallelism_threads(inter_op)
  except RuntimeError:
    pass  # TF already initialised (test_mt: threads share one runtime).


@contextlib.contextmanager
def heartbeats(coordinator, worker: str, task_ids: Sequence[str],
               period: float = _HEARTBEAT_SECONDS,
               progress: Optional[Callable[[], Optional[Tuple[int, int]]]] = None
               ) -> Iterator[None]:
  """Keeps the leases of `task_ids` alive while the body runs.

  Each beat also sends the process's peak memory and, if `progress` returns
  one, the tasks' (done, total).
  """
  stop = threading.Event()

  def beat():
    while not stop.wait(period):
      try:
        current = progress() if progress is not None else None
        coordinator.heartbeat(
            worker, list(task_ids), peak_rss_mib=peak_rss_mib(),
            progress=None if current is None else list(current))
      except Exception:  # pylint: disable=broad-except
        logging.warning('heartbeat failed:\n%s', traceback.format_exc())

  thread = threading.Thread(target=beat, daemon=True)
  thread.start()
  try:
    yield
  finally:
    stop.set()
    thread.join()


def lower_priority(niceness: int) -> None:
  """Raises this process's niceness by `niceness`, for every thread.

  Linux keeps a niceness per thread, and threads inherit it when they are
  created: every thread that exists now (TF's pools, Courier's) is reniced
  as well as the main one, so the whole process yields the CPU.
  """
  if niceness <= 0:
    return
  try:
    tids = [int(t) for t in os.listdir('/proc/self/task')]
  except OSError:
    tids = [0]
  for tid in tids:
    try:
      os.setpriority(os.PRIO_PROCESS, tid, min(
          19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
    except OSError:
      pass  # the thread ended meanwhile


def peak_rss_mib() -> float:
  """This process's peak resident memory so far, in MiB (Linux: KiB units)."""
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _stopping(seconds: float) -> bool:
  """Waits up to `seconds`; True if the program is being stopped."""
  import launchpad as lp  # pylint: disable=g-import-not-at-top
  return lp.wait_for_stop(seconds)


def _worker_name(role: str, index: int) -> str:
  return f'{role}-{index}@{socket.gethostname()}:{os.getpid()}'


class _Worker:
  """The request-work-report loop shared by every worker node."""

  KINDS: Sequence[str] = ()
  ROLE = 'worker'

  def __init__(self, coordinator, settings: WorkerSettings, index: int = 0,
               threads: int = 1, heartbeat_seconds: float = _HEARTBEAT_SECONDS,
               batch_size: int = 1, niceness: int = 0):
    self._coordinator = coordinator
    self._niceness = niceness
    self._settings = settings
    self._index = index
    self._threads = threads
    self._heartbeat_seconds = heartbeat_seconds
    self._batch_size = batch_size
    self._name = _worker_name(self.ROLE, index)
    self._progress: Optional[Tuple[int, int]] = None  # of the tasks in hand
    self._cpu_seconds: Dict[str, float] = {}  # this process's, per task kind

  def run(self) -> None:
    lower_priority(self._niceness)
    configure_threads(self._threads)
    self._coordinator.join(self._name)
    self.setup()
    while True:
      reply = self._coordinator.request(self._name, list(self.KINDS),
                                        self._batch_size,
                                        peak_rss_mib=peak_rss_mib(),
                                        cpu_seconds=dict(self._cpu_seconds))
      if reply['done']:
        return
      tasks = [task_kinds.Task.from_lease(t) for t in reply['tasks']]
      if not tasks:
        if _stopping(_IDLE_SECONDS):
          return
        continue
      ids = [t.task_id for t in tasks]
      self._progress = None
      started = time.process_time()
      with heartbeats(self._coordinator, self._name, ids,
                      self._heartbeat_seconds, lambda: self._progress):
        try:
          self.work(tasks)
        except Exception as e:  # pylint: disable=broad-except
          if not _is_permanent(e):
            raise  # a crash: the lease expires and the task is retried
          for task_id in ids:
            self._coordinator.fail(self._name, task_id,
                                   f'{type(e).__name__}: {e}')
        finally:
          # Every thread's CPU time (TF's pools included) while the batch
          # ran, shared by its tasks; sent with the next request.
          share = (time.process_time() - started) / len(tasks)
          for task in tasks:
            self._cpu_seconds[task.kind] = (
                self._cpu_seconds.get(task.kind, 0.0) + share)

  def setup(self) -> None:
    """Loads what every task of this worker needs (once, before the first)."""

  def _report_progress(self, done: int, total: int) -> None:
    """Sent with the next heartbeat: how far `work` is into its tasks."""
    self._progress = (int(done), int(total))

  def work(self, tasks: List[task_kinds.Task]) -> None:
    raise NotImplementedError


def _is_permanent(error: Exception) -> bool:
  """Errors that running the task again would repeat (bad input, NaN loss)."""
  return isinstance(error, (ValueError, FloatingPointError, FileNotFoundError))


class LearnerWorker(_Worker):
  """Trains grid cells from the Reverb dataset, snapshotting each as it goes."""

  KINDS = (task_kinds.TRAIN,)
  ROLE = 'learner'

  def __init__(self, coordinator, dataset_server, settings: WorkerSettings,
               index: int = 0, threads: int = 1,
               heartbeat_seconds: float = _HEARTBEAT_SECONDS):
    super().__init__(coordinator, settings, index, threads, heartbeat_seconds)
    # A reverb.Client: Launchpad dereferences the ReverbNode's handle.
    self._dataset_server = dataset_server
    self._whole = None  # the fetched dataset ('local' mode), for every cell

  def work(self, tasks):
    from agents import training  # pylint: disable=g-import-not-at-top
    import reverb  # pylint: disable=g-import-not-at-top
    from offline import reverb_dataset  # pylint: disable=g-import-not-at-top
    (task,) = tasks
    cell = task.payload
    settings = self._settings
    workdir = settings.workdir
    batch_size = int(cell.hparams.get('batch_size', 256))

    def iterator(start_step):
      # The first cell waits for the loader node to fill the table, then
      # fetches the dataset once; every cell samples it locally (streaming
      # over loopback would starve a small learner; see
      # offline/reverb_dataset.py), from the batch of the step it starts at.
      if settings.data_mode == 'local' and self._whole is None:
        client = reverb.Client(self._dataset_server.server_address)
        reverb_dataset.wait_until_filled(client, settings.num_transitions,
                                         whole=True)
        self._whole = reverb_dataset.fetch_whole(client)
      return reverb_dataset.make_iterator(
          self._dataset_server.server_address, batch_size=batch_size,
          mode=settings.data_mode, seed=settings.seed,
          num_transitions=settings.num_transitions, start_step=start_step,
          whole=self._whole)

    def on_snapshot(policy_id, path, learner_steps):
      self._coordinator.report_snapshot(self._name, task.task_id, policy_id,
                                        path, int(learner_steps))

    training.train_cell(
        task=settings.task, algorithm=cell.algorithm,
        hparams=cell.hparams, snapshot_steps=cell.snapshot_steps,
        iterator=iterator, cell_id=cell.cell_id,
        cell_dir=os.path.join(workdir, 'checkpoints', cell.cell_id),
        policies_dir=os.path.join(workdir, 'policies'),
        discount=settings.discount, seed=settings.seed,
        on_snapshot=on_snapshot)
    self._coordinator.complete(self._name, task.task_id)


class _DatasetWorker(_Worker):
  """A worker that holds the whole dataset in memory, read from its files."""

  def __init__(self, coordinator, dataset_files: DatasetFiles,
               settings: WorkerSettings, index: int = 0, threads: int = 1,
               heartbeat_seconds: float = _HEARTBEAT_SECONDS,
               batch_size: int = 1, niceness: int = 0):
    super().__init__(coordinator, settings, index, threads, heartbeat_seconds,
                     batch_size, niceness)
    self._dataset_files = dataset_files
    self._dataset = None

  def setup(self):
    from offline import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
    self._dataset = dataset_lib.load_dataset(self._dataset_files.path,
                                             self._dataset_files.task)


class FQEWorker(_DatasetWorker):
  """Re-fits a critic per policy (vectorised over a batch) and computes statistics.

  `fqe` tasks: ORL statistics of the snapshot's own critic, then FQE of the
  batch (the screen). `fqe_bootstrap` tasks (the screen's best candidates):
  FQE again with bootstrap replicates, for the interval of V(s0).
  """

  KINDS = (task_kinds.FQE, task_kinds.BOOTSTRAP)
  ROLE = 'fqe'

  def setup(self):
    from evaluation import policy_kernel  # pylint: disable=g-import-not-at-top
    super().setup()
    # The fixed states each snapshot's distance from the data is measured on.
    self._data_sample = policy_kernel.data_sample(self._dataset.transitions)

  def _config(self, **changes):
    from agents import fqe  # pylint: disable=g-import-not-at-top
    return fqe.FQEConfig(**{'discount': self._settings.discount,
                            **self._settings.fqe, **changes})

  def work(self, tasks):
    screen = [t for t in tasks if t.kind == task_kinds.FQE]
    bootstrap = [t for t in tasks if t.kind == task_kinds.BOOTSTRAP]
    if screen:
      self._screen(screen)
    if bootstrap:
      self._bootstrap(bootstrap)

  def _screen(self, tasks):
    # pylint: disable=g-import-not-at-top
    from agents import fqe
    from agents import snapshots
    from agents import statistics
    from evaluation import policy_kernel
    # pylint: enable=g-import-not-at-top
    loaded = [snapshots.load_snapshot(t.payload.path) for t in tasks]
    orl = [None if s.critic_fn is None else  # trained elsewhere: no critic
           statistics.compute_statistics(
               s.critic_fn, s.policy_fn, self._dataset, self._settings.discount)
           for s in loaded]
    distances = [policy_kernel.distance_from_data(s.policy_fn,
                                                  self._data_sample)
                 for s in loaded]
    results = fqe.vectorized_fitted_q_evaluation(
        loaded, self._dataset, self._config(),
        on_progress=self._report_progress)
    for task, snapshot_stats, distance, result in zip(tasks, orl, distances,
                                                      results):
      error = None
      if result.error is None:
        fqe.save_fqe_critic(result, task.payload.path)
      else:  # the loss became NaN: keep what was recorded before, and why
        error = f'{type(result.error).__name__}: {result.error}'
      self._coordinator.report_statistics(
          self._name, task.task_id, task.payload.policy_id,
          snapshot_stats, result.curve, error=error, data_distance=distance)

  def _bootstrap(self, tasks):
    # pylint: disable=g-import-not-at-top
    from agents import fqe
    from agents import snapshots
    # pylint: enable=g-import-not-at-top
    loaded = [snapshots.load_snapshot(t.payload.path) for t in tasks]
    replicates = int(tasks[0].payload.num_replicates)
    results = fqe.vectorized_fitted_q_evaluation(
        loaded, self._dataset, self._config(num_replicates=replicates),
        on_progress=self._report_progress)
    for task, result in zip(tasks, results):
      error = (None if result.error is None else
               f'{type(result.error).__name__}: {result.error}')
      self._coordinator.report_bootstrap(
          self._name, task.task_id, task.payload.policy_id,
          result.statistics, error=error)


class ModelWorker(_DatasetWorker):
  """Fits the dataset's dynamics ensemble once, then rolls out each policy.

  The `model` task fits the ensemble while the learners train (or loads the
  one kept in WORKDIR/model by an earlier run of the same settings); each
  `model_ope` task batch rolls its snapshots out in every member
  (`agents.dynamics`).
  """

  KINDS = (task_kinds.MODEL, task_kinds.MODEL_OPE)
  ROLE = 'model'
  _model = None  # the ensemble, once fitted or loaded
  _rollout = None  # (its DynamicsConfig, the horizon), read once

  def _config(self, payload):
    from agents.dynamics import config as config_lib  # pylint: disable=g-import-not-at-top
    return config_lib.DynamicsConfig.from_json(payload)

  def _model_dir(self) -> str:
    return os.path.join(self._settings.workdir, 'model')

  def work(self, tasks):
    # pylint: disable=g-import-not-at-top
    from agents import snapshots
    from agents.dynamics import evaluate
    from agents.dynamics import saving
    # pylint: enable=g-import-not-at-top
    fits = [t for t in tasks if t.kind == task_kinds.MODEL]
    rollouts = [t for t in tasks if t.kind == task_kinds.MODEL_OPE]
    for task in fits:
      config = self._config(task.payload.config)
      self._model = evaluate.fit_or_load(self._dataset, config,
                                         self._model_dir(),
                                         on_progress=self._report_progress)
      # A model kept from before the sweep's rollout settings changed
      # (`coordinator.queue_model` queued its rollouts again) takes them.
      saving.record_rollout_settings(self._model_dir(), config)
      self._rollout = None
      self._coordinator.report_model_fit(
          self._name, task.task_id,
          saving.load_meta(self._model_dir())['fit'])
    if not rollouts:
      return
    if self._rollout is None:  # the saved model's settings, the task's length
      meta = saving.load_meta(self._model_dir())
      if meta is None:
        raise FileNotFoundError(
            f'{self._model_dir()} holds no fitted model; run the sweep again '
            'to fit it.')
      config = self._config(meta['config'])
      self._rollout = (config, config.horizon or evaluate.episode_steps(
          self._settings.task, self._settings.time_limit))
    config, horizon = self._rollout
    if self._model is None:
      self._model = saving.load_model(self._model_dir())
    loaded = [snapshots.load_snapshot(t.payload.path) for t in rollouts]
    values = evaluate.evaluate_snapshots(
        self._model, loaded, self._dataset, config, horizon,
        batch_size=len(loaded), on_progress=self._report_progress)
    for task, value in zip(rollouts, values):
      self._coordinator.report_model_values(
          self._name, task.task_id, task.payload.policy_id,
          value.statistics())


class ActorWorker(_Worker):
  """Runs each policy in dm_control for its ground-truth discounted return."""

  KINDS = (task_kinds.GT,)
  ROLE = 'actor'

  def work(self, tasks):
    from evaluation import ground_truth  # pylint: disable=g-import-not-at-top
    (task,) = tasks
    settings = self._settings
    result = ground_truth.ground_truth_of_snapshot(
        task.payload.path, task=settings.task,
        num_episodes=settings.gt_episodes, discount=settings.discount,
        time_limit=settings.time_limit)
    self._coordinator.report_ground_truth(
        self._name, task.task_id, task.payload.policy_id,
        result.to_dict())

