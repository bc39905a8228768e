"""Dataset errors the user can fix: one sentence naming the input."""


class DatasetError(ValueError):
  """A dataset directory, shard or field that cannot be used as it is."""
