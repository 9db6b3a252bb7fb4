"""Outputs on an object store (`--out s3://bucket/prefix`, any fsspec URI): every file is first written into
a local mirror folder of this machine with the local guarantees (`io.atomic`), then published.

Publishing a file uploads it under a temporary key beside its target (`.tmp-<token>-<name>`) and moves
it onto the target, so a reader never sees part of an object; a sequence's `report.json` is published
after its sample files and frame rows, the stale objects of an earlier run are removed after that, and
a dataset's `manifest.json` is published last of all. As with the local folders (a sample folder is
renamed into place, then the next), a reader during a rerun's publish may see some of the new run's
objects beside the old report; once the report is there, every object it lists is that run's. The
mirror lives under the run's scratch folder, one per output URI; any machine rebuilds what it needs
of it from the store (`pull`).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import uuid
from pathlib import Path
from typing import Iterable, Sequence

import fsspec

from scenemotion.digest import sha256_json
from scenemotion.errors import ConfigError
from scenemotion.io.atomic import atomic_path

LOCAL_PROTOCOLS = frozenset({"file", "local"})


def is_remote(out: str | Path | None) -> bool:
    """Whether `out` names an fsspec store other than this machine's files (s3://, memory://, gcs://, ...)."""
    if out is None or isinstance(out, Path):
        return False
    protocol = fsspec.core.split_protocol(str(out))[0]
    return protocol is not None and protocol not in LOCAL_PROTOCOLS


def local_folder(out: str | Path) -> Path:
    """A local output folder given as a path or a `file://` URI."""
    text = str(out)
    return Path(fsspec.core.strip_protocol(text) if text.startswith(("file://", "local://")) else text)


def mirror_folder(uri: str, scratch: str | Path) -> Path:
    """This machine's local mirror of the output store `uri` (under `scratch`, one folder per URI)."""
    return Path(scratch).resolve() / "outputs" / sha256_json(uri.rstrip("/"))[:16]


def state_mirror(uri: str) -> Path:
    """The local mirror of `uri` under this machine's state folder (`$SCENEMOTION_STATE`, default `.scenemotion`)."""
    return mirror_folder(uri, Path(os.environ.get("SCENEMOTION_STATE", ".scenemotion")) / "scratch")


class Publisher:
    """Publish files of a local mirror folder to the same relative keys under an fsspec URI."""

    def __init__(self, uri: str) -> None:
        self.uri = uri.rstrip("/")
        try:
            self.fs, self.base = fsspec.core.url_to_fs(self.uri)
        except (ImportError, ValueError) as exc:
            raise ConfigError(f"--out {uri}: {exc}; install the store's fsspec package (s3: pip install "
                              "'scenemotion[s3]') or give a local folder") from None
        self.base = self.base.rstrip("/")

    def key(self, rel: str) -> str:
        return f"{self.base}/{rel}".rstrip("/")

    def url(self, rel: str = "") -> str:
        return f"{self.uri}/{rel}".rstrip("/")

    def put(self, local: Path, rel: str) -> None:
        """Upload `local` to `rel`: under a temporary key first, then moved onto `rel`."""
        target = self.key(rel)
        parent, name = target.rsplit("/", 1)
        tmp = f"{parent}/.tmp-{uuid.uuid4().hex[:12]}-{name}"
        self.fs.put_file(str(local), tmp)
        try:
            self.fs.mv(tmp, target)
        except BaseException:
            with contextlib.suppress(Exception):
                self.fs.rm(tmp)
            raise

    def put_files(self, root: Path, rels: Iterable[str], last: Sequence[str] = ()) -> list[str]:
        """Upload `root/<rel>` for each rel, those in `last` after every other one; the rels uploaded."""
        rels = sorted(set(rels))
        order = [r for r in rels if r not in last] + [r for r in last if r in rels]
        for rel in order:
            self.put(root / rel, rel)
        return order

    def put_tree(self, root: Path, folder: str, last: Sequence[str] = (), prune: bool = True,
                 before_last: Sequence[str] = ()) -> list[str]:
        """Publish every file under `root/folder` (names starting with "." are staging, skipped), then the
        files `before_last` (relative to `root`), then the `last` ones (relative to `folder`); with `prune`,
        then remove the objects under `folder` that the local folder no longer has (an earlier run's samples)."""
        local = root / folder
        rels = [str(p.relative_to(root)) for p in sorted(local.rglob("*"))
                if p.is_file() and not any(part.startswith(".") for part in p.relative_to(local).parts)]
        tail = [f"{folder}/{name}" for name in last]
        done = self.put_files(root, [r for r in rels if r not in tail])
        done += self.put_files(root, before_last)
        done += self.put_files(root, [r for r in rels if r in tail], tail)
        if prune:
            keep = {self.key(r) for r in done}
            for key in self.fs.find(self.key(folder)):  # only under `folder`: `before_last` files stay
                if key not in keep:
                    self.fs.rm(key)
        return done

    def exists(self, rel: str) -> bool:
        return bool(self.fs.exists(self.key(rel)))

    def has_folder(self, rel: str) -> bool:
        """Whether any object lies under `rel/` (object stores have no folders of their own)."""
        return bool(self.fs.find(self.key(rel), maxdepth=None))

    def pull(self, rel: str, root: Path) -> bool:
        """Download `rel` into `root/rel` (atomically) when the store has it; whether it did."""
        key = self.key(rel)
        if not self.fs.exists(key):
            return False
        with atomic_path(root / rel) as tmp:
            self.fs.get_file(key, str(tmp))
        return True

    def glob(self, pattern: str) -> list[str]:
        """Relative keys under the URI matching `pattern` (fsspec glob), sorted."""
        prefix = self.base + "/"
        return sorted(str(k)[len(prefix):] for k in self.fs.glob(self.key(pattern)) if str(k).startswith(prefix))

    def files(self, folder: str = "") -> list[str]:
        """Every object under `folder` (relative keys), sorted; temporary keys left out."""
        prefix = self.base + "/"
        keys = self.fs.find(self.key(folder)) if folder else self.fs.find(self.base)
        return sorted(str(k)[len(prefix):] for k in keys
                      if str(k).startswith(prefix) and not os.path.basename(str(k)).startswith(".tmp-"))

    def sha256(self, rel: str, chunk: int = 1 << 20) -> tuple[str, int]:
        """(sha256, bytes) of the object at `rel`, streamed."""
        h, n = hashlib.sha256(), 0
        with self.fs.open(self.key(rel), "rb") as f:
            while block := f.read(chunk):
                h.update(block)
                n += len(block)
        return h.hexdigest(), n
