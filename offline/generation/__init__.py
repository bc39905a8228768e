"""Making a dataset in the RL Unplugged format when the user has none.

play.py plays the behaviour runs (Acme's D4PG learner on a synchronous,
seeded replay in synchronous_d4pg.py, or random), checkpointing between
episodes (run_checkpoint.py) into a run cache (run_cache.py); runs.py plays
many runs at once, assembly.py writes their episodes as RL Unplugged shards,
config.py is a dataset's settings, dataset_cache.py the default dataset's
home, rendering.py a state dataset's episodes as pixels, cli.py
`ohs-make-dataset`.
"""
