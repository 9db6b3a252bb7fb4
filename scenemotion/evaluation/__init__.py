"""The paper's evaluation on rooms unseen in training (`scenemotion evaluate`): Table 1 (anchors), Table 2
(paths), Table 3 and the supplement's physical table (motions), anchor semantic correctness and time per stage.

One room is the unit of work: `evaluate_room(room, settings, models, stats_dir=...)` returns a JSON-able part,
`evaluate_reference(corpus, settings, stats_dir=...)` the corpus' train frames for the FD floor, `aggregate(parts)`
pools them exactly and `write_results(results, out_dir)` writes results.json, RESULTS.md and the plots.
`run_evaluation` does all of it in one process.
"""

from scenemotion.evaluation.aggregate import aggregate
from scenemotion.evaluation.report import write_results
from scenemotion.evaluation.room_eval import evaluate_reference, evaluate_room, load_eval_models
from scenemotion.evaluation.rooms import RoomSpec, corpus_rooms, folder_rooms, resolve_rooms
from scenemotion.evaluation.run import run_evaluation
from scenemotion.evaluation.settings import DEFAULT_EVAL, EvalSettings

__all__ = ["DEFAULT_EVAL", "EvalSettings", "RoomSpec", "aggregate", "corpus_rooms", "evaluate_reference",
           "evaluate_room", "folder_rooms", "load_eval_models", "resolve_rooms", "run_evaluation", "write_results"]
