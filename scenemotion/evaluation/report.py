"""`write_results`: results.json, RESULTS.md (the paper's tables, laid out like the paper's, with its own numbers
beside ours as rows of a different dataset) and the PNG plots, into one folder, each file written atomically.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

import scenemotion.evaluation.paper as paper
from scenemotion.evaluation.motion_table import MIN_ACTION_FRAMES
from scenemotion.evaluation.plots import plot_cluster_histogram, plot_penetration
from scenemotion.io.atomic import write_bytes_atomic
from scenemotion.metrics import FRACTIONS

DIFFERENT_DATASET = ("Rows in *italics* are the paper's own numbers on PROX (and Matterport3D in the supplement): "
                     "a different dataset, body model (SMPL-X, VPoser) and feature set — compare orderings, not "
                     "values.")


def fmt(x: float | None, nd: int = 2) -> str:
    """A table cell: `nd` decimals, "–" for a missing value."""
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _pair(a: float | None, b: float | None, nd: int = 2) -> str:
    return f"{fmt(a, nd)} / {fmt(b, nd)}"


def _pct(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def table1_markdown(t1: dict[str, Any], s: dict[str, Any]) -> list[str]:
    """Table 1 (diversity, w/o / w/ optimisation) and the anchors' plausibility and semantic correctness;
    `t1` = results["table1"], `s` = results["settings"]."""
    k = s["kmeans_k"]
    lines = [f"{s['anchors_per_action']} anchors per action ({', '.join(s['anchor_actions'])}) per room, one "
             f"sequence per (room, action); K-means K = {k} (numpy, k-means++, {s['kmeans_restarts']} restarts, "
             f"seed {s['seed']}) over (θ, t, φ) (*Anchor*) and (t, φ) (*Position*), averaged over (room, action); "
             f"entropy in nats (ceiling ln {k} = {math.log(k):.2f}), cluster = mean distance to the assigned centre. "
             "Each cell: w/o / w/ optimisation. θ is our 222-d pose code, not VPoser's 32-d: cluster distances do "
             "not compare with the paper's.", ""]
    by = {(r["method"], r["optimised"]): r for r in t1["rows"]}
    keys = ("anchor_entropy", "anchor_cluster", "position_entropy", "position_cluster")
    rows = [[m] + [_pair(by[m, False][key], by[m, True][key]) for key in keys] for m in paper.TABLE1["PROX"]]
    for dataset, methods in paper.TABLE1.items():
        rows += [[f"*{m} (paper, {dataset})*"] + [_pair(*v[key]) for key in keys] for m, v in methods.items()]
    lines += _table(["Method", "Anchor entropy ↑", "Anchor cluster ↑", "Position entropy ↑", "Position cluster ↑"],
                    rows)
    lines += ["", "Anchor plausibility (per anchor, body vertices in the scene SDF) and semantic correctness (the "
              "pelvis over the footprint of a chair, sofa or bed for *sit*, of a bed or sofa for *lie*; from the "
              "rooms' furniture layout):", ""]
    rate_rows = [[r["method"], "w/" if r["optimised"] else "w/o"] +
                 [fmt(r[key], 3) for key in ("non_collision", "contact", "contact_2cm", "sit_over_seat",
                                             "lie_over_bed")] for r in t1["rows"]]
    lines += _table(["Method", "opt", "non-collision ↑", "contact (any SDF < 0) ↑", "contact (within 2 cm) ↑",
                     "sit: pelvis over a seat ↑", "lie: pelvis over a bed/sofa ↑"], rate_rows)
    skipped = [f"{room}: {a} ({why})" for room, acts in t1["actions"].items() for a, why in acts.items() if why != "ok"]
    if skipped:
        lines += ["", "Skipped: " + "; ".join(skipped)]
    return lines


def table2_markdown(t2: dict[str, Any], s: dict[str, Any]) -> list[str]:
    """Table 2: path STD at the fractions and the naturalness proxy (our stand-in for the user study)."""
    n = s["paths_per_pair"]
    fr = ["1/6", "1/3", "1/2", "2/3", "5/6"][:len(FRACTIONS)]
    ends = "the ends of the corpus human walks" if t2["human"] else "far-apart walkable cells"
    lines = [f"{s['path_pairs']} start/goal pairs per room ({ends}), "
             f"{n} paths per method and pair; STD (m) of the distance to the standard-A* path at each fraction of "
             "arc length, averaged over pairs. A naturalness proxy replaces the paper's user study: turning per metre "
             "(0.25 m resampling), mean clearance to obstacles, length over standard A*, mean distance to the "
             "human walk between the same ends.", ""]
    rows = []
    for r in t2["rows"]:
        std = r["std"] or [None] * len(fr)
        rows.append([r["method"]] + [fmt(v, 3) for v in std] +
                    [fmt(r["distinct"], 1), fmt(r["turning_deg_per_m"], 1), fmt(r["clearance_m"], 3),
                     fmt(r["length_ratio"], 3), fmt(r["to_human_m"], 3), "–"])
    h = t2["human"]
    if h:
        rows.append(["corpus human walks (mean distance, not STD)"] + [f"({fmt(v, 3)})" for v in h["distance"]] +
                    ["–", fmt(h["turning_deg_per_m"], 1), fmt(h["clearance_m"], 3), fmt(h["length_ratio"], 3), "0",
                     "–"])
    names = {"standard": "Standard", "random": "Random Noise", "shared": "Shared Noise",
             "neural": "Ours (Neural Mapper)"}
    for key, (std, study) in paper.TABLE2.items():
        rows.append([f"*{names[key]} (paper, PROX)*"] + [fmt(v, 3) for v in std] + ["–"] * 5 + [study])
    lines += _table(["Method"] + [f"STD@{f} ↑" for f in fr] +
                    [f"distinct / {n}", "turning °/m", "clearance m", "length / standard", "to human walk m",
                     "user study (paper)"], rows)
    if not t2["human"]:
        lines += ["", "No human reference walks in these rooms: the human row and the distance to it are skipped."]
    if t2["skipped"]:
        lines += ["", "Skipped pairs: " + "; ".join(t2["skipped"])]
    return lines


def fd_by_action_markdown(t3: dict[str, Any]) -> list[str]:
    """Table 3's w/o and w/ OPT FD split by frame label: each action's synthesized frames against the test frames
    of the same label (where the optimisation moves away from the human frames); empty without labels."""
    actions = sorted({a for r in t3["rows"] for a in r.get("fd_by_action", {})})
    if not actions:
        return []
    names = paper.METHOD_NAMES
    rows = []
    for a in actions:
        row = [a]
        for r in t3["rows"]:
            v = r.get("fd_by_action", {}).get(a)
            row += [fmt(v["fd_wo"]), fmt(v["fd_w"])] if v else ["–", "–"]
        first = next(r for r in t3["rows"] if a in r.get("fd_by_action", {}))
        v = first["fd_by_action"][a]
        rows.append(row + [f"{v['frames_wo']} / {v['frames_w']} / {v['test_frames']} ({names[first['method']]})"])
    header = ["action"] + [f"{names[r['method']]} {c}" for r in t3["rows"] for c in ("w/o", "w/")] + \
        ["frames w/o / w/ / test"]
    return ["", "FD by action: the w/o and w/ OPT frames of each label (transitions `a_to_b` included) against the "
            f"test frames of the same label, same features; a label with fewer than {MIN_ACTION_FRAMES} frames in "
            "any of the three is left out. A label with fewer frames than features has a rank-deficient covariance, "
            "and FD's small-sample bias grows as the frames shrink: compare w/o with w/ of one label, not labels with "
            "each other. The whole-motion FD above is one Gaussian over every label, so it also moves with the mix.",
            ""] + _table(header, rows)


def table3_markdown(t3: dict[str, Any], s: dict[str, Any]) -> list[str]:
    """Table 3 (FD, APD) and the supplement's physical-plausibility table."""
    ref = t3["reference"]
    first = t3["rows"][0]
    lines = [f"{t3['pairs']} anchor pairs over the rooms (two distinct actions among sit, stand, lie, squat that the "
             f"room affords), {s['motions_per_pair']} motions per pair, each with its own Neural Mapper path and "
             "completion seed, shared by the three methods. w/o and w/ OPT: the first "
             f"{s['opt_pairs']} pair(s) of each room ({first['motions']['w/sub']} motions, "
             f"{first['frames']['w/sub']} frames per method); *all pairs*: w/o OPT over "
             f"{first['motions']['wo/all']} motions ({first['frames']['wo/all']} frames) per method. FD: squared "
             "Fréchet distance between Gaussian fits of room-independent per-frame features (pose code, heading-free "
             "root orientation, pelvis height, horizontal speed) of the synthesized frames and the rooms' human "
             f"test frames ({ref['test_frames']}). APD: world joints resampled to {s['apd_frames']} frames, mean "
             "pairwise distance per pair, averaged over pairs.", ""]
    names = paper.METHOD_NAMES
    rows = [[names[r["method"]], fmt(r["fd_wo"]), fmt(r["fd_w"]), fmt(r["apd_wo"]), fmt(r["apd_w"]),
             fmt(r["fd_wo_all"]), fmt(r["apd_wo_all"])] for r in t3["rows"]]
    if ref["fd_train_vs_test"] is not None:
        rows.append(["corpus train frames vs test frames (floor)", fmt(ref["fd_train_vs_test"])] + ["–"] * 5)
    rows += [[f"*{m} (paper, PROX)*", fmt(v["fd"][0]), fmt(v["fd"][1]), fmt(v["apd"][0]), fmt(v["apd"][1]), "–", "–"]
             for m, v in paper.TABLE3.items()]
    lines += _table(["Method", "FD w/o OPT ↓", "FD w/ OPT ↓", "APD w/o OPT ↑", "APD w/ OPT ↑",
                     "FD w/o OPT (all pairs) ↓", "APD w/o OPT (all pairs) ↑"], rows)
    if ref["test_frames"] < 2:
        lines += ["", "No human reference motion in these rooms (a folder of meshes): FD and the reference rows are "
                  "skipped."]
    lines += fd_by_action_markdown(t3)
    lines += ["", "### Supplement: physical plausibility", "",
              "Over the optimised pairs; non-collision and contact pooled over frames, in %; contact (PSI/PLACE) = "
              "any vertex inside the scene, contact 2 cm = any vertex within 2 cm of a surface; stance foot skate "
              "(m/s, stance detected before optimisation, the same feet after) averaged over motions; penetration "
              "mean over vertices and frames (mm); outside room = frames with a vertex behind a wall, under the "
              "floor or beyond the scanned area, in %.", ""]
    keys = (("non_collision", _pct, 2), ("contact", _pct, 2), ("contact_2cm", _pct, 2), ("skate_mps", None, 4),
            ("penetration_m", lambda v: None if v is None else 1e3 * v, 3), ("outside_room", _pct, 2))

    def cells(wo: dict, w: dict | None) -> list[str]:
        out = []
        for key, scale, nd in keys:
            f = scale or (lambda v: v)
            out += [fmt(f(wo[key]), nd), fmt(f(w[key]), nd) if w else "–"]
        return out

    rows = [[names[r["method"]]] + cells(r["wo"], r["w"]) + [f"{r['motions']} ({r['frames']})"] for r in t3["physical"]]
    if ref["physical"]:
        rows.append(["corpus test frames (human)"] + cells(ref["physical"], None) +
                     [f"{ref['runs']} runs ({ref['test_frames']})"])
    for dataset, methods in paper.PHYSICAL.items():
        for m, v in methods.items():
            rows.append([f"*{m} (paper, {dataset})*", fmt(v["non_collision"][0]), fmt(v["non_collision"][1]),
                         fmt(v["contact"][0]), fmt(v["contact"][1])] + ["–"] * 8 +
                        [f"user study {v['user_study']}" if "user_study" in v else f"APD {_pair(*v['apd'])}"])
    lines += _table(["Method", "non-collision % w/o ↑", "w/ ↑", "contact % w/o ↑", "w/ ↑", "contact 2 cm % w/o", "w/",
                     "foot skate m/s w/o ↓", "w/ ↓", "penetration mm w/o ↓", "w/ ↓", "outside room % w/o ↓", "w/ ↓",
                     "motions (frames)"], rows)
    if t3["skipped"]:
        lines += ["", f"Skipped anchor-pair candidates ({len(t3['skipped'])}): " + "; ".join(t3["skipped"][:10]) +
                  (" …" if len(t3["skipped"]) > 10 else "")]
    return lines


#: the pipeline's order of stages in the timings table
STAGE_ORDER = ("anchors", "anchors: pose", "anchors: place", "anchors: refine", "anchors: optimize", "planning",
               "completion (ours)", "completion (ours_star)", "completion (linear)", "optimisation", "body")


#: the gait statistics of the plausibility table, with the share of the mocap value the issue asks for
GAIT_ROWS = (("stance_ratio", "stance ratio (foot planted)", 2), ("step_length_legs", "step length / leg length", 2),
             ("mid_stance_speed_mps", "mid-stance ankle speed (m/s)", 3), ("swing_height_m", "swing height (m)", 3),
             ("alternation", "left/right alternation", 2), ("stride_time_cv", "stride-time CV", 3),
             ("pelvis_bob_m", "pelvis bob (m, p-p)", 3), ("cadence_spm", "cadence (steps/min)", 0),
             ("speed_mps", "walking speed (m/s)", 2), ("segments", "walking runs", 0), ("seconds", "seconds", 0))


def plausibility_markdown(p: dict[str, Any], s: dict[str, Any]) -> list[str]:
    """The plausibility table (`plausibility_table.pool`): failures, furniture, physical measures, anchor support."""
    pct = lambda x: fmt(_pct(x), 2)  # noqa: E731
    lines = [f"{p['rooms']} rooms × {s['plausibility_seeds']} seeds of `{','.join(s['plausibility_actions'])}` "
             f"(lie left out where nothing affords it), one sample each: {p['samples']} samples, {p['frames']} frames. "
             "Measured as report.json measures every sample; definitions in docs/design.md, section Metrics.", ""]
    rows = [["sequences failing", f"{len(p['failed_sequences'])} of {p['sequences']}"],
            ["samples failing (in sequences that ran)", f"{len(p['failed_samples'])}"],
            ["of those failures: reachability", f"{p['reachability_failures']}"],
            ["non-collision (vertices)", f"{pct(p['non_collision'])} %"],
            ["frames with a vertex ≥ 5 cm inside the scene", f"{pct(p['deep_penetration'])} %"],
            ["frames with a vertex outside the room", f"{pct(p['outside_room'])} %"],
            ["floating frames (no vertex within 3 cm)", f"{pct(p['floating_frames'])} %"],
            ["unsupported frames (nothing under the body within 3 cm, hands aside)",
             f"{pct(p['unsupported_frames'])} %" if "unsupported_frames" in p else "–"],
            ["contact within 2 cm (per frame)", f"{pct(p['contact_2cm'])} %"],
            ["largest vertex move per frame (m)", f"{fmt(p['max_vertex_move_m'], 3)} (median over samples "
                                                   f"{fmt(p['median_max_vertex_move_m'], 3)})"]]
    lines += _table(["measure", "value"], rows)
    lines += ["", "Per action, at the anchor frames: the right furniture (by the room's semantics / by the furniture "
              "item under the contact point), the share of limb ends resting on something and how high the "
              "highest one is (a raised leg, an arm in the air):", ""]
    arows = [[a, str(c["anchors"]), pct(c["semantic"]), pct(c["furniture"]), pct(c["resting"]),
              fmt(c["lifted_max_m"], 3), pct(c["lifted_over_10cm"])] for a, c in p["per_action"].items()]
    lines += _table(["action", "anchors", "semantics ok %", "furniture ok %", "limbs resting %", "highest limb (m)",
                     "anchors with a limb > 10 cm up %"], arows)
    failures = p["failed_sequences"] + p["failed_samples"]
    if failures:
        lines += ["", "Failures:", ""] + [f"- {f['room']} seed {f['seed']}: {f['error'][:240]}" for f in failures]
    return lines


def gait_markdown(p: dict[str, Any], ref: dict[str, Any]) -> list[str]:
    """The gait table: the synthesized steady walking beside the reference columns, with ratios to the mocap."""
    columns = {"synthesized": p.get("gait", {}), **ref.get("columns", {})}
    mocap = columns.get("CMU mocap")
    header = ["statistic"] + list(columns) + (["synthesized / mocap"] if mocap else [])
    rows = []
    for key, label, nd in GAIT_ROWS:
        cells = [label] + [fmt(c.get(key), nd) for c in columns.values()]
        if mocap:
            a, b = columns["synthesized"].get(key), mocap.get(key)
            ok = a is not None and b is not None and abs(b) > 1e-9 and key not in ("segments", "seconds")
            cells.append(fmt(a / b, 2) if ok else "")
        rows.append(cells)
    lines = ["Steady walking (pelvis upright and moving ≥ 0.3 m/s; `metrics.gait.steady_walking`) of the synthesized "
             "sequences, the corpus' walks and the CMU walking clips the corpus uses, by the same statistics "
             "(`metrics.gait`); medians over walking runs.", ""] + _table(header, rows)
    for name, why in ref.get("notes", {}).items():
        lines += ["", f"{name}: not measured ({why})."]
    return lines


def timings_markdown(timings: dict[str, Any]) -> list[str]:
    """Time per stage, ms per unit (an anchor, a path, a motion, a frame), one torch thread."""
    order = sorted(timings, key=lambda n: STAGE_ORDER.index(n) if n in STAGE_ORDER else len(STAGE_ORDER))
    rows = [[name, timings[name]["unit"], f"{timings[name]['units']:g}", fmt(timings[name]["s"], 1),
             fmt(timings[name]["ms_per_unit"], 2)] for name in order]
    return ["Measured inside Table 3's runs (the pipeline's own stage functions, one torch thread; the machine may be "
            "shared, so compare ratios):", ""] + _table(["stage", "unit", "units", "total s", "ms per unit"], rows)


def results_markdown(results: dict[str, Any]) -> str:
    """RESULTS.md: what was evaluated, then every table that was measured, the timings and the plots."""
    s = results["settings"]
    rooms = ", ".join(f"{r['room_id']}" for r in results["rooms"])
    splits = {r["split"] for r in results["rooms"]}
    where = ("the corpus test split: rooms unseen in training" if splits == {"test"} else
             "make-room rooms no training corpus used and their scans, without human reference motion"
             if splits == {"unseen"} else "a folder of scene meshes, without human reference motion")
    lines = ["# Evaluation results", "",
             f"Rooms: {rooms} ({where}). Seed {s['seed']}; settings digest `{results['settings_digest']}`.",
             "Checkpoints: " + ", ".join(f"{k} `{v[:12]}`" for k, v in sorted(results["checkpoints"].items())) + "."]
    if results.get("command"):
        lines += ["", f"Command: `{results['command']}` ({fmt(results.get('total_wall_s'), 0)} s wall)."]
    lines += ["", DIFFERENT_DATASET]
    sections = (("table1", "## Table 1: human-scene interaction anchors", table1_markdown),
                ("table2", "## Table 2: diverse path planning", table2_markdown),
                ("table3", "## Table 3: motion completion (FD, APD)", table3_markdown))
    for key, title, render in sections:
        if results.get(key):
            lines += ["", title, ""] + render(results[key], s)
    if results.get("plausibility"):
        lines += ["", "## Plausibility in rooms never seen", ""] + plausibility_markdown(results["plausibility"], s)
        lines += ["", "## Gait", ""] + gait_markdown(results["plausibility"], results.get("gait_reference", {}))
    if results["timings"]:
        lines += ["", "## Time per stage", ""] + timings_markdown(results["timings"])
    plots = results.get("plot_files", {})
    if plots:
        lines += ["", "## Plots", ""] + [f"- {what}: `{rel}`" for what, rel in plots.items()]
    return "\n".join(lines) + "\n"


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-able: {type(x).__name__}")


def _dumps(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True, default=_json_default, allow_nan=False) + "\n").encode()


def write_part(part: dict[str, Any], path: str | Path) -> Path:
    """One `evaluate_room` / `evaluate_reference` part as JSON, atomically (`aggregate` takes it back as is)."""
    write_bytes_atomic(path, _dumps(part))
    return Path(path)


def write_results(results: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """Write `<out_dir>/plots/*.png`, `RESULTS.md` and `results.json` (last); returns the files by name."""
    out_dir = Path(out_dir)
    plots_dir = out_dir / "plots"
    plots_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if results.get("table1"):
        files["anchor clusters"] = plot_cluster_histogram(results["table1"], plots_dir / "anchor_clusters.png")
    for room, png in results["plots"]["paths"].items():
        target = plots_dir / f"paths_{room}.png"
        if Path(png).resolve() != target.resolve():
            shutil.copyfile(png, target)
        files[f"paths {room}"] = target
    if results.get("table3") and results["table3"]["trace"]:
        files["per-frame penetration"] = plot_penetration(results["table3"]["trace"], plots_dir / "penetration.png")
    results = {**results, "plot_files": {k: str(p.relative_to(out_dir)) for k, p in files.items()}}
    write_bytes_atomic(out_dir / "RESULTS.md", results_markdown(results).encode())
    files["RESULTS.md"] = out_dir / "RESULTS.md"
    write_bytes_atomic(out_dir / "results.json", _dumps(results))
    files["results.json"] = out_dir / "results.json"
    return files
