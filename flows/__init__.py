"""Prefect flows that compose the stage tasks of `tasks/`: one room, a collection fanned out on Dask,
training, reprocessing after retraining and the scheduled dataset job (see README "Scaling out")."""

import tasks  # noqa: F401  (sets Prefect's home and analytics defaults before Prefect is imported)
