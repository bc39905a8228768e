"""Plumbing every package may use: quiet logs in every process, the CLI runner."""

from common import quiet as _quiet

_quiet.configure()
