"""The dataset browser: `OUT/index.html`, a static page over an output folder's reports, previews and GLBs.

    from scenemotion.browse import write_browser
    write_browser("out")            # → out/index.html (open it, or `scenemotion browse out --serve`)

`data` turns the reports into rows, `page` writes the page (vendored three.js player in `static/`), `serve`
is the optional local HTTP server (browsers refuse to let a file:// page read motion.glb).
"""

from __future__ import annotations

from scenemotion.browse.data import browse_data
from scenemotion.browse.page import browser_files, write_browser
from scenemotion.browse.serve import make_server

__all__ = ["browse_data", "browser_files", "make_server", "write_browser"]
