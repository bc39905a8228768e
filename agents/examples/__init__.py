"""Worked examples of extending the agents package (see docs/extending.md)."""
