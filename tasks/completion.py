"""Task: stage 3, the completed motion through the anchors along the paths.

Cached by the paths' key, the completion config and method, and the completion and pose-CVAE sha256s.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

completion = stage_task("completion", sequence.completion)
