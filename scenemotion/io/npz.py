"""`.npz` files that are byte-identical for identical arrays (fixed zip timestamps), written atomically.

`numpy.savez` stamps every member with the current time, so two runs with the same seed would differ
in bytes; outputs here must not.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from scenemotion.io.atomic import atomic_path

_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], compress: bool = False) -> Path:
    """Write `arrays` as `<key>.npy` members of a zip at `path` (readable with `np.load`), atomically."""
    path = Path(path)
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as zf:
            for key in sorted(arrays):
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_EPOCH)
                info.compress_type = method
                with zf.open(info, "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(arrays[key]), allow_pickle=False)
    return path
