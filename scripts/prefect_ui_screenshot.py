"""Screenshot a page of a Prefect server's UI in headless Debian chromium, failing when the UI cannot reach
its API (a blank page with "Can't connect to Server API") or does not show the text asked for.

    .venv/bin/python scripts/prefect_ui_screenshot.py http://127.0.0.1:PORT [--path /runs/flow-run/ID]
        [--expect TEXT ...] [--out docs/images/prefect_ui.png] [--width 1500 --height 950]

Used for the README's picture of a collection run (`scenemotion collection ... --keep-server` prints the
UI's address; `collection.json` holds the flow run's id) and by the UI test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

CHROMIUM = Path("/usr/bin/chromium")
NO_API = "Can't connect to Server API"


class UiError(RuntimeError):
    """The UI page did not show what it should."""


def screenshot(ui: str, path: str = "/runs", expect: Sequence[str] = (), out: Path | None = None,
               size: tuple[int, int] = (1500, 950), timeout_s: float = 60.0) -> str:
    """Open `ui` + `path`, wait until every `expect` text is on the page, save a PNG to `out`; the page's text."""
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        raise UiError("Debian chromium is not installed (apt-get install chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--use-angle=swiftshader"])
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(ui.rstrip("/") + path)
            deadline_ms = timeout_s * 1000
            try:
                page.wait_for_function(
                    "(texts) => texts.every(t => document.body.innerText.includes(t))"
                    " || document.body.innerText.includes(" + repr(NO_API) + ")",
                    arg=list(expect) or [""], timeout=deadline_ms)
            except Exception as exc:  # noqa: BLE001 — say what the page showed instead
                raise UiError(f"{ui}{path}: {list(expect)} not shown within {timeout_s:.0f} s; the page says: "
                              f"{page.inner_text('body')[:400]!r}") from exc
            text = page.inner_text("body")
            if NO_API in text:
                raise UiError(f"{ui}{path}: the UI cannot reach its API ({NO_API}); check /ui-settings")
            page.wait_for_timeout(1500)  # let charts and lists settle before the picture
            if out is not None:
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out))
            return text
        finally:
            browser.close()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ui", help="the UI's address, e.g. http://127.0.0.1:4200")
    ap.add_argument("--path", default="/runs")
    ap.add_argument("--expect", action="append", default=[])
    ap.add_argument("--out", type=Path, default=Path("docs/images/prefect_ui.png"))
    ap.add_argument("--width", type=int, default=1500)
    ap.add_argument("--height", type=int, default=950)
    args = ap.parse_args(argv)
    try:
        screenshot(args.ui, args.path, args.expect, args.out, (args.width, args.height))
    except UiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
