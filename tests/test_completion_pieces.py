"""How Stage 3 cuts a planned path into pieces (`completion.inference.split_points`): the getting-down piece
before a seat or bed starts where the walk ends on walkable floor, not inside the furniture the connector
crosses, and no walking piece is longer than a walk at the pieces' pace allows."""

from __future__ import annotations

import numpy as np

from scenemotion.completion.inference import connector_lengths, piece_count, split_points
from scenemotion.config import DEFAULT_COMPLETION
from scenemotion.planning.plan import PlannedPath


def _path(length_m: float, off_grid_end_m: float, step_m: float = 0.05) -> PlannedPath:
    """A straight path along x whose last `off_grid_end_m` is the connector onto a bed."""
    x = np.arange(0.0, length_m + 1e-9, step_m)
    return PlannedPath(xy=np.column_stack([x, np.zeros_like(x)]), z=np.zeros(len(x)), yaw=np.zeros(len(x)),
                       connector=x > length_m - off_grid_end_m + 1e-9, cells=np.zeros((0, 2), int), cost=0.0,
                       method="astar", seed=0)


def test_the_getting_down_piece_covers_the_whole_connector_onto_the_bed() -> None:
    path = _path(3.0, 0.9)
    start_m, end_m = connector_lengths(path)
    assert start_m == 0.0 and abs(end_m - 0.9) < 0.051
    bounds = split_points(path.length_m, "stand", "lie", DEFAULT_COMPLETION, (start_m, end_m))
    # the last walking anchor stands where the connector leaves the walkable floor, not 0.5 m before the pelvis
    assert abs(bounds[-2] - (path.length_m - end_m)) < 1e-9
    short = split_points(path.length_m, "stand", "lie", DEFAULT_COMPLETION, (0.0, 0.2))
    assert abs(short[-2] - (path.length_m - DEFAULT_COMPLETION.transition_piece_m)) < 1e-9  # at least 0.5 m
    upright = split_points(path.length_m, "stand", "stand", DEFAULT_COMPLETION, (start_m, end_m))
    assert len(upright) == 3 and abs(upright[-1] - path.length_m) < 1e-9  # a standing end has no transition


def test_no_walking_piece_is_longer_than_the_piece_length() -> None:
    longest = DEFAULT_COMPLETION.piece_length_m
    for length in np.linspace(0.3, 9.0, 88):
        n = piece_count(length, longest)
        assert length / n <= longest + 1e-9
        assert n == 1 or length / (n - 1) > longest  # and no more pieces than needed
        bounds = split_points(length, "sit", "lie", DEFAULT_COMPLETION, (0.6, 0.9))
        pieces = np.diff(bounds)
        assert np.all(pieces > 0) and bounds[0] == 0.0 and abs(bounds[-1] - length) < 1e-9
        assert pieces.max() <= longest + 1e-9
        if 0.6 + 0.9 < 0.75 * length:  # room for both transitions and a walk: each transition is its connector
            np.testing.assert_allclose([pieces[0], pieces[-1]], [0.6, 0.9], atol=1e-9)


def test_connector_lengths_at_either_end_and_for_a_path_off_the_grid() -> None:
    x = np.arange(0.0, 2.0001, 0.05)
    both = PlannedPath(xy=np.column_stack([x, 0 * x]), z=0 * x, yaw=0 * x, connector=(x < 0.3) | (x > 1.5),
                       cells=np.zeros((0, 2), int), cost=0.0, method="astar", seed=0)
    start_m, end_m = connector_lengths(both)
    assert abs(start_m - 0.3) < 0.051 and abs(end_m - 0.5) < 0.051
    off = PlannedPath(xy=both.xy, z=both.z, yaw=both.yaw, connector=np.ones(len(x), bool), cells=both.cells,
                      cost=0.0, method="astar", seed=0)
    assert connector_lengths(off) == (2.0, 2.0)  # no walkable sample: the whole path is connector from either end
