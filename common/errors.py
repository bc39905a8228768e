"""Errors shared by the packages that evaluate a policy."""


class PolicySpecError(ValueError):
  """A policy whose observations or actions do not fit a task or a dataset.

  Raised by FQE (`agents.fqe`), ground truth (`evaluation.ground_truth`) and
  the import of policies trained elsewhere (`agents.external`), each with one
  sentence naming the policy and what does not fit; a ValueError, so the
  command-line tools print it as the user's error (exit code 2).
  """
