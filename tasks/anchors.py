"""Task: stage 1, interaction anchors of every sample of a sequence.

Cached by the scene, actions, seed, sample count, anchor config and the anchor checkpoints' sha256s.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

anchors = stage_task("anchors", sequence.anchors)
