"""Fixed-length motion windows for people who train on scenemotion's outputs (issue 17, item 8).

`load(folder, window=60, ...)` reads the frame table (`io.frame_table`) of a `populate` /
`collection` `--out` folder or a `generate_dataset` version folder, keeps the samples that the report
lists as made (failed samples and failed sequences never), filters them by the report's per-sample
metrics, splits by scene and returns a torch `Dataset` whose items are windows of W frames:

    pose (W, D) float32 pose code · transl (W, 3) · global_orient (W, 6) · joints (W, J, 3)
    labels (W,) int64 indices into `.labels` · scene_id, sequence_id (str) · sample, start (int)
    metrics {name: float} (the sample's numeric report metrics; nan where a sample has none)

The train/val split hashes each scene id (`scene_split`): a scene's split never depends on which other
scenes exist or their order, so adding rooms to a dataset never moves a scene between train and val.
Everything selected is held in memory (about 1.4 kB per frame for the Anny body; `fields` drops arrays).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pyarrow.parquet as pq
import torch
from torch.utils.data import Dataset

from scenemotion.errors import InputFileError
from scenemotion.io.frame_table import frame_arrays, read_metadata

#: the array fields a window can carry, in the frame table's column names
FIELDS = ("pose", "transl", "global_orient", "joints")
SPLITS = ("train", "val", "all")
log = logging.getLogger(__name__)

REPORT_FORMAT = "scenemotion.report/1"
DATASET_FORMAT = "scenemotion.dataset/1"
_USAGE = ("pass the folder `scenemotion populate --out` / `scenemotion collection --out` wrote (report.json and "
          "frames/), or a dataset version folder <root>/<name>/<version> (manifest.json)")


class DatasetFolderError(InputFileError):
    """A folder given to `load` is not an output or dataset folder, or its files disagree."""


def _corpus_labels() -> tuple[str, ...]:
    """The corpus' frame labels (walk, stand, sit, lie, squat and the transitions), in their fixed order."""
    from scenemotion.datasets.corpus.episodes import LABELS

    return tuple(LABELS)


def scene_split(scene_id: str, val_fraction: float, seed: int = 0) -> str:
    """"val" for about `val_fraction` of scene ids, else "train": sha256 of (seed, scene id) read as a number
    in [0, 1), so each scene's split depends on its id alone (stable across runs, orders and added scenes)."""
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction={val_fraction}: use a fraction in [0, 1]")
    digest = hashlib.sha256(f"{int(seed)}\0{scene_id}".encode()).digest()
    return "val" if int.from_bytes(digest[:8], "big") / 2.0 ** 64 < val_fraction else "train"


@dataclass(frozen=True)
class SampleInfo:
    """One made sample of the folder: where its frames are and what its report says about it."""

    scene_id: str
    sequence_id: str
    sample: int
    file: Path  #: its sequence's frame table
    metrics: Mapping[str, Any] = field(default_factory=dict)  #: the report's per-sample metrics


def resolve_folder(folder: str | Path) -> tuple[Path, dict[str, Any] | None]:
    """(the folder holding report.json and frames/, its manifest or None): a dataset name folder with
    LATEST resolves to its newest version. Raises DatasetFolderError naming the folder and the fix."""
    root = Path(folder)
    if not root.is_dir():
        raise DatasetFolderError(root, "no such folder", _USAGE)
    if not (root / "manifest.json").exists() and (root / "LATEST").is_file():
        root = root / (root / "LATEST").read_text().strip()
    manifest = None
    if (root / "manifest.json").exists():
        manifest = json.loads((root / "manifest.json").read_text())
        if manifest.get("format") != DATASET_FORMAT:
            raise DatasetFolderError(root / "manifest.json", f"format {manifest.get('format')!r}, not "
                                     f"{DATASET_FORMAT!r}", _USAGE)
    report = root / "report.json"
    if not report.is_file() or not (root / "frames").is_dir():
        missing = "report.json" if not report.is_file() else "frames/"
        raise DatasetFolderError(root, f"not a scenemotion output or dataset folder (no {missing})", _USAGE)
    return root, manifest


def catalogue(folder: str | Path) -> list[SampleInfo]:
    """Every made sample of an output or dataset folder, sorted by (scene, sequence, sample): those of
    sequences whose status is ok or partial (a failed sequence's rows from an earlier run are left out) and,
    in a dataset version, only those of the frame files its manifest lists (checked by row count)."""
    root, manifest = resolve_folder(folder)
    report = json.loads((root / "report.json").read_text())
    if report.get("format") != REPORT_FORMAT:
        raise DatasetFolderError(root / "report.json", f"format {report.get('format')!r}, not {REPORT_FORMAT!r}",
                                 _USAGE)
    listed = None
    if manifest is not None:
        listed = {}
        for f in manifest.get("files", []):
            if "rows" not in f:  # the manifest lists every file; the frame table's carry their row count
                continue
            path = root / f["path"]
            if not path.is_file() or pq.read_metadata(path).num_rows != int(f["rows"]):
                raise DatasetFolderError(path, "missing or changed since the manifest was written",
                                         "regenerate the dataset version (generate_dataset) or restore the file")
            listed[path] = f
    out = []
    for scene_id, scene in sorted(report.get("scenes", {}).items()):
        ok = {seq for seq, rec in scene.get("sequences", {}).items() if rec.get("status") in ("ok", "partial")}
        for s in scene.get("samples", []):
            file = root / "frames" / f"scene={scene_id}" / f"{s['sequence_id']}.parquet"
            if s["sequence_id"] in ok and (listed is None or file in listed):
                out.append(SampleInfo(scene_id, s["sequence_id"], int(s["sample"]), file, s.get("metrics", {})))
    return sorted(out, key=lambda i: (i.scene_id, i.sequence_id, i.sample))


def _numeric_metrics(samples: Sequence[SampleInfo]) -> tuple[str, ...]:
    """The top-level numeric metric names of any of `samples`, sorted (nested ones like `gait` left out)."""
    names = {k for s in samples for k, v in s.metrics.items()
             if isinstance(v, (int, float)) and not isinstance(v, bool)}
    return tuple(sorted(names))


def _as_float(value: Any) -> float:
    """A metric as a float for batching: nan for a missing or non-numeric one (None, a dict)."""
    return float(value) if isinstance(value, (int, float)) else math.nan


class MotionWindows(Dataset):
    """Windows of `window` frames every `stride` frames of each selected sample (a sample shorter than the
    window gives none); items as the module docstring says. Build it with `load`."""

    def __init__(self, samples: Sequence[SampleInfo], window: int, stride: int, fields: Sequence[str] = FIELDS,
                 labels: Sequence[str] | None = None) -> None:
        if window < 1 or stride < 1:
            raise ValueError(f"window={window}, stride={stride}: both must be at least 1 frame")
        unknown = set(fields) - set(FIELDS)
        if unknown:
            raise ValueError(f"fields {sorted(unknown)} unknown: choose from {FIELDS}")
        self.window, self.stride, self.fields = int(window), int(stride), tuple(fields)
        self.samples: tuple[SampleInfo, ...] = tuple(samples)
        self.metric_names = _numeric_metrics(self.samples)
        self.meta: dict[str, Any] = {}
        arrays: dict[str, list[np.ndarray]] = {k: [] for k in self.fields}
        actions: list[np.ndarray] = []
        by_file: dict[Path, list[SampleInfo]] = {}
        for s in self.samples:  # catalogue order: a sequence's samples are consecutive
            by_file.setdefault(s.file, []).append(s)
        for file, group in by_file.items():
            self.meta = self.meta or read_metadata(file)
            table = pq.read_table(file, columns=["sample", "frame", "action", *self.fields])
            sample_col, frame_col = table.column("sample").to_numpy(), table.column("frame").to_numpy()
            cols = frame_arrays(table)
            action_col = np.asarray(table.column("action").to_pylist(), dtype=object)
            for s in group:
                rows = np.flatnonzero(sample_col == s.sample)
                rows = rows[np.argsort(frame_col[rows], kind="stable")]
                expected = int(s.metrics.get("frames", len(rows)))
                if not len(rows) or len(rows) != expected or not np.array_equal(frame_col[rows], np.arange(len(rows))):
                    raise DatasetFolderError(file, f"sample {s.sample} has {len(rows)} frame rows, its report says "
                                             f"{expected}", "rerun populate for this sequence")
                for k in self.fields:
                    arrays[k].append(cols[k][rows])
                actions.append(action_col[rows])
        self._arrays = {k: np.concatenate(v) if v else np.zeros((0,), np.float32) for k, v in arrays.items()}
        self._lengths = np.asarray([len(a) for a in actions], np.int64)
        all_actions = np.concatenate(actions) if actions else np.zeros(0, object)
        vocab = list(labels) if labels is not None else list(_corpus_labels())
        if labels is None:
            vocab += sorted(set(all_actions.tolist()) - set(vocab))
        index = {name: k for k, name in enumerate(vocab)}
        missing = sorted(set(all_actions.tolist()) - set(index))
        if missing:
            raise ValueError(f"frame labels {missing} are not in the given labels {vocab}: add them")
        self.labels: tuple[str, ...] = tuple(vocab)
        self._label_ids = np.asarray([index[a] for a in all_actions.tolist()], np.int64)
        self._starts = np.concatenate([[0], np.cumsum(self._lengths)[:-1]]).astype(np.int64)
        windows = [(j, start) for j, t in enumerate(self._lengths) for start in range(0, int(t) - self.window + 1,
                                                                                     self.stride)]
        self._windows = np.asarray(windows, np.int64).reshape(-1, 2)
        self._metrics = [{k: _as_float(s.metrics.get(k)) for k in self.metric_names} for s in self.samples]

    @property
    def scenes(self) -> tuple[str, ...]:
        """The scene ids of the selected samples, sorted."""
        return tuple(sorted({s.scene_id for s in self.samples}))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.meta.get("joint_names", ()))

    @property
    def fps(self) -> float | None:
        return float(self.meta["fps"]) if "fps" in self.meta else None

    @property
    def conventions(self) -> dict[str, Any]:
        """Units, axes, 6D order and skeleton of the arrays (the frame table's `conventions` metadata)."""
        return dict(self.meta.get("conventions", {}))

    def __len__(self) -> int:
        return len(self._windows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        j, start = (int(v) for v in self._windows[i])
        a = int(self._starts[j]) + start
        s = self.samples[j]
        item: dict[str, Any] = {k: torch.from_numpy(self._arrays[k][a:a + self.window].copy()) for k in self.fields}
        item.update(labels=torch.from_numpy(self._label_ids[a:a + self.window].copy()), scene_id=s.scene_id,
                    sequence_id=s.sequence_id, sample=s.sample, start=start, metrics=dict(self._metrics[j]))
        return item

    def __repr__(self) -> str:
        return (f"MotionWindows({len(self)} windows of {self.window} frames, stride {self.stride}, "
                f"{len(self.samples)} samples in {len(self.scenes)} scenes)")


def load(folder: str | Path, window: int = 60, stride: int | None = None, *, min_non_collision: float | None = None,
         where: Callable[[Mapping[str, Any]], bool] | None = None, split: str = "all", val_fraction: float = 0.1,
         seed: int = 0, fields: Sequence[str] = FIELDS, labels: Sequence[str] | None = None) -> MotionWindows:
    """Windows of `window` frames every `stride` (default: `window`, no frame twice) of the made samples of
    an output or dataset folder that pass the quality filter, in the scenes of `split`.

    `min_non_collision`: keep samples whose report metric `non_collision` is at least this (a sample without
    it is dropped); `where(metrics)`: any other test of a sample's report metrics. `split`: "train", "val"
    (`scene_split(scene_id, val_fraction, seed)`) or "all". `labels`: a fixed label vocabulary (default:
    the corpus' labels, then any other label found, sorted)."""
    if split not in SPLITS:
        raise ValueError(f"split={split!r}: use one of {SPLITS}")
    samples = catalogue(folder)
    made = len(samples)
    if min_non_collision is not None:
        samples = [s for s in samples if float(s.metrics.get("non_collision", -math.inf)) >= min_non_collision]
    if where is not None:
        samples = [s for s in samples if where(s.metrics)]
    if split != "all":
        samples = [s for s in samples if scene_split(s.scene_id, val_fraction, seed) == split]
    data = MotionWindows(samples, window, window if stride is None else stride, fields, labels)
    if not len(data):  # a DataLoader over it fails with a message that names none of this
        log.warning("load(%s): no windows: %d made samples, %d pass the quality filter and split %r, a window "
                    "needs %d frames", folder, made, len(samples), split, window)
    return data
