"""Prefect markdown artifacts and log tables: one per room (its samples' metrics, failed sequences, where
the outputs are) and one per collection (rooms, stages cached/computed, failures), readable in the UI.

Artifact keys are Prefect's (lowercase letters, digits, dashes): a room's key is its id made so, with a
short digest when the id had characters beyond letters, digits, `_`, `.` and `-` (ids of any script stay apart).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any, Sequence

from scenemotion.pipeline.report import read_sequence_report
from scenemotion.pipeline.request import RoomJob

#: per-sample metrics a room's artifact shows: (report key, column, format)
ROOM_COLUMNS = (("frames", "frames", "{:d}"), ("non_collision", "non-collision", "{:.4f}"),
                ("contact_2cm", "contact 2 cm", "{:.3f}"), ("floating_frames", "floating", "{:.3f}"),
                ("unsupported_frames", "unsupported", "{:.3f}"),
                ("deep_penetration", "deep 5 cm", "{:.3f}"), ("max_vertex_move_m", "max move m", "{:.3f}"),
                ("stance_skate_mps", "skate m/s", "{:.3f}"))


def artifact_key(kind: str, name: str) -> str:
    """`<kind>-<name>` in Prefect's key alphabet (`_`, `.` and capitals folded); a digest of `name` is added
    when it had characters beyond those."""
    slug = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
    if re.search(r"[^A-Za-z0-9_.-]", name) or not slug:  # another script or punctuation: keep such ids apart
        slug = f"{slug}-{hashlib.sha256(name.encode()).hexdigest()[:8]}".strip("-")
    return f"{kind}-{slug}"[:200]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-style markdown table; `|` in a cell is escaped."""
    def cell(v: Any) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _fmt(fmt: str, value: Any) -> str:
    if value is None:
        return "–"
    try:
        return fmt.format(int(value) if fmt == "{:d}" else float(value))
    except (TypeError, ValueError):
        return str(value)


def room_markdown(room: RoomJob, outcome: dict[str, Any]) -> str:
    """A room's artifact: per sequence and sample the key metrics, failed sequences with their errors, and
    the folder its outputs are in."""
    rows, failed = [], []
    for job in room.jobs():
        seq = outcome["sequences"].get(job.sequence_id, {})
        if seq.get("status") == "failed":
            failed.append((job.sequence_id, seq.get("error") or ""))
            continue
        doc = read_sequence_report(job) if room.out is not None else None
        for sample in (doc or {}).get("samples", []):
            m = sample.get("metrics", {})
            rows.append([job.sequence_id, sample.get("sample"), *(_fmt(f, m.get(k)) for k, _, f in ROOM_COLUMNS)])
        for bad in (doc or {}).get("failed_samples", []):
            failed.append((f"{job.sequence_id} sample {bad['sample']}", f"{bad['stage']}: {bad['error']}"))
    parts = [f"# {room.scene_id}", f"Scene `{room.scene}` · status **{outcome['status']}** · "
             f"{outcome.get('seconds', 0):.1f} s"]
    if rows:
        parts.append(markdown_table(["sequence", "sample", *(c for _, c, _ in ROOM_COLUMNS)], rows))
    if failed:
        parts.append("## Failed\n\n" + markdown_table(["sequence", "error"], failed))
    if room.publish:
        parts.append(f"Outputs: `{room.publish}/{room.scene_id}`")
    elif room.out is not None:
        folder = Path(room.out) / room.scene_id
        parts.append(f"Outputs: [{folder}]({folder.as_uri() if folder.is_absolute() else folder})")
    return "\n\n".join(parts)


def collection_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """One row per stage: cached and computed calls, and compute seconds, over the collection's rooms."""
    compute: dict[str, float] = {}
    for room in summary.get("rooms", {}).values():
        for seq in room.get("sequences", {}).values():
            for stage, rec in seq.get("stages", {}).items():
                compute[stage] = compute.get(stage, 0.0) + float(rec.get("compute_s", 0.0))
    return [[stage, c["cached"], c["computed"], f"{compute.get(stage, 0.0):.1f}"]
            for stage, c in summary.get("stages", {}).items()]


def collection_markdown(summary: dict[str, Any], out: str) -> str:
    """The collection's artifact: rooms ok / failed, stage calls cached vs computed, retried rooms, failures."""
    n, bad = summary["scenes"], summary["failed"]
    parts = [f"# Collection: {n - bad} of {n} rooms ok",
             f"{summary.get('seconds', 0):.1f} s after the cluster started ({summary.get('startup_s', 0):.1f} s); "
             f"at most {summary.get('max_in_flight', '–')} rooms in flight; outputs `{out}`",
             markdown_table(["stage", "cached", "computed", "compute s"], collection_rows(summary))]
    retried = summary.get("retried") or {}
    if retried:
        parts.append("## Retried rooms (a worker died)\n\n" + markdown_table(
            ["room", "attempts"], sorted(retried.items())))
    failures = summary.get("failures") or {}
    if failures:
        parts.append("## Failed rooms\n\n" + markdown_table(["room", "error"], sorted(failures.items())))
    return "\n\n".join(parts)


def summary_text(summary: dict[str, Any]) -> str:
    """The flow's summary as plain-text lines for its log: totals, then one aligned row per stage."""
    n, bad = summary["scenes"], summary["failed"]
    rows = collection_rows(summary)
    lines = [f"{n - bad} of {n} rooms ok in {summary.get('seconds', 0):.1f} s "
             f"(cluster start {summary.get('startup_s', 0):.1f} s, at most {summary.get('max_in_flight', '–')} "
             "rooms in flight)",
             f"{'stage':<14}{'cached':>8}{'computed':>10}{'compute s':>12}"]
    lines += [f"{r[0]:<14}{r[1]:>8}{r[2]:>10}{r[3]:>12}" for r in rows]
    for room, attempts in sorted((summary.get("retried") or {}).items()):
        lines.append(f"retried {room}: {attempts} attempts (a worker died)")
    for room, error in sorted((summary.get("failures") or {}).items()):
        lines.append(f"failed {room}: {error}")
    return "\n".join(lines)
