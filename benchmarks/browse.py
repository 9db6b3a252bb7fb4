"""Dataset browser at scale: `scenemotion browse` on a synthetic output folder of N samples, opened in Chromium.

Builds `<tmp>/out` with N samples (2 per sequence, 50 sequences per scene, 1 % failed sequences) whose
sequence reports copy one real sample's metrics with noise, merged by the real `merge_reports`; with
`--from OUT` (a real populate output) every sample folder hard-links that output's first preview.png and
motion.glb, so file checks and thumbnails are real. Prints the page build time, index.html size, and in
headless Chromium: load to first table render, the load event, a click-sort of a metric, a threshold filter.

    .venv/bin/python benchmarks/browse.py --from out [--samples 5000]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenemotion.browse import make_server, write_browser  # noqa: E402
from scenemotion.pipeline.report import REPORT_FORMAT, merge_reports  # noqa: E402


def synthetic_out(out: Path, n_samples: int, source: Path | None) -> None:
    """An output folder of `n_samples` samples in sequence reports, merged into report.json."""
    real = json.loads((source / "report.json").read_text()) if source else None
    base = next(s for sc in real["scenes"].values() for s in sc["samples"]) if real else \
        {"metrics": {"non_collision": 0.97, "contact": 0.7, "foot_skate_mps": 0.05, "frames": 208}}
    files = {name: source / base["folder"] / name for name in ("preview.png", "motion.glb")} if real else {}
    rng = np.random.default_rng(0)
    per_seq, seq_per_scene = 2, 50
    n_seq = (n_samples + per_seq - 1) // per_seq
    actions = [["sit", "stand"], ["sit", "lie", "stand"], ["lie", "stand"], ["squat", "walk"]]
    for q in range(n_seq):
        scene_id, acts = f"room_{q // seq_per_scene:03d}", actions[q % len(actions)]
        seq_id = f"{'-'.join(acts)}_seed{q % seq_per_scene}"
        folder = out / scene_id / seq_id
        folder.mkdir(parents=True)
        entry = {"format": REPORT_FORMAT, "scene_id": scene_id, "sequence_id": seq_id, "scene": f"{scene_id}.ply",
                 "actions": acts, "seed": q % seq_per_scene, "samples_requested": per_seq}
        if q % 100 == 99:
            entry.update(status="failed", error="NoReachableSeatError: no seat a body can reach", samples=[])
        else:
            samples = []
            for k in range(per_seq):
                metrics = {key: (round(float(v) * float(rng.uniform(0.9, 1.1)), 5) if isinstance(v, float) else v)
                           for key, v in base["metrics"].items()}
                rel = f"{scene_id}/{seq_id}/sample_{k}"
                (out / rel).mkdir()
                for name, src in files.items():
                    os.link(src, out / rel / name)
                samples.append({"sample": k, "seed": int(rng.integers(1 << 31)), "metrics": metrics, "folder": rel})
            entry.update(status="ok", error=None, samples=samples)
        (folder / "report.json").write_text(json.dumps(entry))
    merge_reports(out)


def main() -> None:
    """Build, write the page, time it in Chromium."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=5000)
    ap.add_argument("--from", dest="source", type=Path, default=None, help="a real populate output")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        synthetic_out(out, args.samples, args.source)
        print(f"synthetic out      {args.samples} samples in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        page_path = write_browser(out)
        print(f"write_browser      {1e3 * (time.perf_counter() - t0):.0f} ms, index.html "
              f"{page_path.stat().st_size / 1e6:.2f} MB")
        server = make_server(out, port=0)
        import threading

        threading.Thread(target=server.serve_forever, daemon=True).start()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=args.chromium,
                                        args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
            for url in (page_path.as_uri(), f"http://127.0.0.1:{server.server_port}/index.html"):
                for _ in range(2):  # the first load warms the disk cache
                    page = browser.new_page(viewport={"width": 1600, "height": 1000})
                    page.goto(url)
                    page.wait_for_function("window.smBrowser !== undefined")
                ready, player = page.evaluate("[window.smReady, "
                                              "performance.getEntriesByName('sm-player')[0].startTime]")
                nav = page.evaluate("(({responseEnd, loadEventEnd}) => [responseEnd, loadEventEnd])"
                                    "(performance.getEntriesByType('navigation')[0])")
                received, load = nav
                rows = page.evaluate("document.querySelectorAll('#rows tbody tr').length")
                t = page.evaluate("""() => { const t = performance.now();
                    document.querySelector('th[data-sort="m:non_collision"]').click();
                    return performance.now() - t; }""")
                f = page.evaluate("""() => { const t = performance.now(); const v = document.getElementById('f-value');
                    document.getElementById('f-metric').value = 'non_collision';
                    document.getElementById('f-metric').dispatchEvent(new Event('change'));
                    v.value = '0.97'; v.dispatchEvent(new Event('input'));
                    return performance.now() - t; }""")
                count = page.text_content("#count")
                print(f"{url.split(':')[0]:<6} html received {received:.0f} ms, table rendered {ready:.0f} ms, "
                      f"player made {player:.0f} ms, load event {load:.0f} ms, {rows} rows in the DOM; "
                      f"sort {t:.0f} ms; threshold filter {f:.0f} ms ({count})")
                page.close()
            browser.close()
        server.shutdown()


if __name__ == "__main__":
    main()
