"""`OUT/index.html`: the static dataset browser of an output folder (last step after populate / collection).

One HTML file with the page's CSS, script and data (one JSON blob) inline, plus the vendored three.js bundle
beside it (`OUT/index.files/three-viewer.min.js`, a classic script so the page works from file://). Both are
written atomically and only from sorted inputs, so the same outputs give the same bytes.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path
from typing import Any, Collection

from scenemotion.browse.data import browse_data
from scenemotion.io.atomic import atomic_path

STATIC = Path(__file__).parent / "static"
#: the folder beside index.html that holds the vendored viewer script
ASSET_DIR = "index.files"
VIEWER_JS = "three-viewer.min.js"


def _json_for_script(doc: dict[str, Any]) -> str:
    """`doc` as JSON that is safe inside a <script> element (no `<` can close it)."""
    return json.dumps(doc, ensure_ascii=False, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def render_page(data: dict[str, Any]) -> str:
    """The page's HTML for `browse_data`'s `data`."""
    template = (STATIC / "index.template.html").read_text(encoding="utf-8")
    parts = {"{{TITLE}}": html.escape(data["title"]), "{{CSS}}": (STATIC / "browse.css").read_text(encoding="utf-8"),
             "{{VIEWER}}": f"{ASSET_DIR}/{VIEWER_JS}", "{{JS}}": (STATIC / "browse.js").read_text(encoding="utf-8"),
             "{{DATA}}": _json_for_script(data)}
    # one pass: what is put in (an error message, the script) is never scanned for placeholders again
    return re.sub(r"\{\{(TITLE|CSS|VIEWER|JS|DATA)\}\}", lambda m: parts[m.group(0)], template)


def _write_if_changed(path: Path, payload: bytes) -> None:
    """Write `payload` to `path` atomically, unless the file already holds exactly these bytes."""
    try:
        if path.read_bytes() == payload:
            return
    except OSError:
        pass
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)


def browser_files(out: str | Path) -> list[Path]:
    """The files `write_browser` writes under `out` (to publish them with the outputs)."""
    return [Path(out) / "index.html", Path(out) / ASSET_DIR / VIEWER_JS]


def write_browser(out: str | Path, title: str | None = None, present: Collection[str] | None = None) -> Path:
    """Write `<out>/index.html` (and its viewer script) for the reports under `out`; returns the page's path.

    `present`: the files that exist, when `out` is the mirror of an output store (its listing).
    Raises InputFileError naming `out` when it holds no report.json."""
    out = Path(out)
    data = browse_data(out, title, present)
    _write_if_changed(out / ASSET_DIR / VIEWER_JS, (STATIC / VIEWER_JS).read_bytes())
    page = out / "index.html"
    _write_if_changed(page, render_page(data).encode("utf-8"))
    return page
