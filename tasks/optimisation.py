"""Task: stage 4, the motion optimisation (feet, penetration, smoothness) of every sample.

Cached by the completed motion's key and the optimisation config.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

optimisation = stage_task("optimisation", sequence.optimisation)
