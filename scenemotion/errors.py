"""Errors raised for bad input anywhere in scenemotion.

Every exception names the input that is wrong and says what to do about it, in one line, so the
CLI can print it as-is and a collection run can record it against the room that failed.
"""

from __future__ import annotations

from pathlib import Path


def _rebuild_error(cls: type, message: str, state: dict) -> "ScenemotionError":
    """An error unpickled without calling its constructor (whose arguments differ from `args`)."""
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class ScenemotionError(Exception):
    """Base class: a problem with the user's input or environment, not a bug in scenemotion."""

    exit_code: int = 2

    def __reduce__(self) -> tuple:
        # Errors cross process boundaries (Dask workers, Prefect task results); the default pickling
        # would call __init__ with the formatted message alone and fail for multi-argument errors.
        return (_rebuild_error, (type(self), str(self), dict(self.__dict__)))


class InputFileError(ScenemotionError):
    """An input file cannot be used: the message is `<path>: <problem>; <fix>`."""

    def __init__(self, path: str | Path, problem: str, fix: str) -> None:
        self.path = str(path)
        self.problem = problem
        self.fix = fix
        super().__init__(f"{self.path}: {problem}; {fix}")


class SceneError(InputFileError):
    """A scene mesh (or its semantics sidecar) cannot be used."""


class SceneNotFoundError(SceneError):
    """The scene file does not exist."""


class UnreadableSceneError(SceneError):
    """The file exists but no mesh could be parsed from it."""


class EmptySceneError(SceneError):
    """The file parsed but holds no triangles."""


class NonFiniteSceneError(SceneError):
    """Vertices contain NaN or infinity."""


class SceneScaleError(SceneError):
    """The scene's extent is implausible for a room: most likely wrong units or a wrong up axis."""


class NoFloorError(SceneError):
    """No horizontal, upward-facing surface large enough to stand on was found."""


class SemanticsError(SceneError):
    """The `<scene>.labels.json` sidecar is malformed or does not match the mesh."""


class ConfigError(ScenemotionError):
    """A configuration value is out of range or of the wrong kind."""


class CacheCorruptError(ScenemotionError):
    """A cache entry failed its integrity check. Callers rebuild it; users rarely see this."""


class FurnitureLibraryError(ScenemotionError):
    """A furniture library (Sweet Home 3D `.sh3f`) is missing or unreadable."""


class BodyModelError(ScenemotionError):
    """A body model cannot be loaded: unknown name or topology, missing or corrupt model files."""


class UnknownBodyModelError(BodyModelError):
    """The requested body model or topology is not one scenemotion knows; the message lists those it does."""

    def __init__(self, what: str, name: str, known: tuple[str, ...] | list[str]) -> None:
        self.name = name
        self.known = tuple(known)
        super().__init__(f"unknown body {what} {name!r}; use one of: {', '.join(self.known)}")


class BodyInputError(ScenemotionError):
    """Pose code, global orientation or translation tensors of the wrong shape for the body model."""


class MotionFileError(InputFileError):
    """A motion file (BVH, a PROX fitting, a mocap folder) is missing, malformed or unusable."""


class UnknownActionError(ScenemotionError):
    """An anchor action is not one the anchor models know; the message lists those they do."""

    def __init__(self, action: str, known: tuple[str, ...] | list[str]) -> None:
        self.action = action
        self.known = tuple(known)
        super().__init__(f"unknown action {action!r}; use one of: {', '.join(self.known)}")


class NoPlacementError(ScenemotionError):
    """The scene has no valid place for an action (no seat for "sit", no bed or sofa for "lie")."""

    def __init__(self, action: str, scene: str, problem: str, pose_dependent: bool = False) -> None:
        self.action = action
        self.scene = scene
        #: True when another drawn pose may fit (every candidate of this pose penetrates), False when the
        #: room itself has no place (no surface of the kind, none reachable)
        self.pose_dependent = pose_dependent
        super().__init__(f"{scene}: no valid place for action {action!r} ({problem}); "
                         f"drop {action!r} from the actions or use a scene that affords it")


class CheckpointError(InputFileError):
    """A trained model checkpoint is missing, corrupt or does not match the code that loads it."""


class UnreachableError(ScenemotionError):
    """Path planning found no walkable route between two ends (or an end has no walkable cell near it)."""

    def __init__(self, start: object, goal: object, problem: str) -> None:
        self.start = start
        self.goal = goal
        super().__init__(f"no walkable route from {start} to {goal} ({problem}); move an end onto the floor, "
                         f"shrink the avoid-regions or check the scene's walkability map")


class MetricInputError(ScenemotionError):
    """An array given to a metric has the wrong shape, is empty or holds NaN/inf."""


class SampleFailuresError(ScenemotionError):
    """Every sample of a sequence failed (each sample's own error is in the report)."""

    def __init__(self, what: str, errors: dict[int, str]) -> None:
        self.errors = dict(errors)
        first = "; ".join(f"sample {k}: {e}" for k, e in sorted(errors.items())[:3])
        super().__init__(f"{what}: every sample failed ({first}{' …' if len(errors) > 3 else ''})")
