"""Task: body, metrics and every output file of a sequence (motion.npz, preview, GLB, frames, report).

Cached by the optimised motion's key, the output folder and the export switches; retried on I/O errors.
"""

from scenemotion.pipeline import sequence
from tasks.common import stage_task

export = stage_task("export", sequence.export, retries=2)
