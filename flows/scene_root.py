"""The scene root of deployments: flow runs started through the Prefect API take scene paths as parameters,
so a run reads scenes only under a configured root (`$SCENEMOTION_SCENE_ROOT`, or the flows' `scene_root`
parameter, which may only narrow the variable's root). `..`, absolute paths elsewhere, remote URIs outside a remote root and symlinks that leave
the root are refused with an error naming the scene and the root. Without a root nothing is checked (the
CLI on one's own machine). Relative scenes are taken from the working directory, as everywhere else.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from scenemotion.errors import ConfigError

#: the environment variable that sets the root for every flow run of a worker
SCENE_ROOT_ENV = "SCENEMOTION_SCENE_ROOT"
_GLOB_CHARS = frozenset("*?[")


def configured_root(scene_root: str | None = None) -> str | None:
    """The scene root in force: the `scene_root` parameter, else `$SCENEMOTION_SCENE_ROOT`, else None (no
    check). With both, the parameter must lie inside the variable's root: whoever may start runs can
    narrow the worker's root, never widen it."""
    env = os.environ.get(SCENE_ROOT_ENV) or None
    if scene_root and env:
        try:
            scene_under_root(scene_root, env)
        except ConfigError:
            raise ConfigError(f"scene_root {scene_root!r} is outside this worker's ${SCENE_ROOT_ENV} {env}; give a "
                              "scene_root inside it, or none") from None
    return scene_root or env


def _refuse(scene: str, root: str, why: str) -> ConfigError:
    return ConfigError(f"scene {scene!r} is refused: {why}; give a scene under the scene root {root} "
                       f"(set by the scene_root parameter or ${SCENE_ROOT_ENV})")


def _literal_prefix(path: Path) -> Path:
    """The part of a path or glob pattern before its first wildcard component."""
    parts = []
    for part in path.parts:
        if _GLOB_CHARS & set(part):
            break
        parts.append(part)
    return Path(*parts) if parts else Path(".")


def scene_under_root(scene: str, root: str, cwd: str | Path | None = None) -> str:
    """`scene` (a path, glob pattern or URI) unchanged when it lies under `root`; else a ConfigError.

    Local scenes are resolved (relative ones from `cwd`, default the working directory; symlinks followed)
    and must stay inside the resolved root; a remote root (`s3://bucket/scenes`) admits only URIs below it."""
    if any(part == ".." for part in scene.replace("\\", "/").split("/")):
        raise _refuse(scene, root, "'..' is not allowed in scene paths")
    local = scene.removeprefix("file://")
    if "://" in root:
        if "://" not in local or not local.startswith(root.rstrip("/") + "/"):
            raise _refuse(scene, root, "it is not below the remote scene root")
        return scene
    if "://" in local:
        raise _refuse(scene, root, "remote scenes are outside a local scene root")
    base = Path(cwd) if cwd is not None else Path.cwd()
    path = Path(local) if Path(local).is_absolute() else base / local
    real_root = (Path(root) if Path(root).is_absolute() else base / root).resolve()
    real = _literal_prefix(path).resolve()
    if not real.is_relative_to(real_root):
        what = "a symlink leads out of the root" if _literal_prefix(path).absolute().is_relative_to(real_root) \
            else "it is outside the root"
        raise _refuse(scene, root, f"{what} (it is {real})")
    return scene


def scenes_under_root(scenes: Iterable[str], root: str | None) -> list[str]:
    """Every scene of `scenes` checked against `root` (None: all of them, unchecked)."""
    return [scene_under_root(s, root) if root else s for s in scenes]
