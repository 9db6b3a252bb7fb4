"""Task: stage 2, a planned path between consecutive anchors for every sample.

Cached by the anchors' key, the planning config and method, and the Neural Mapper's sha256.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

planning = stage_task("planning", sequence.planning)
