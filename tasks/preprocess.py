"""Task: preprocess a scene into the shared scene cache (SDF, floor and walkability maps, BPS).

Cached by the scene file's sha256 and the preprocessing config; retried on I/O errors.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

preprocess = stage_task("preprocess", sequence.preprocess, retries=2)
