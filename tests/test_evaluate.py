"""`scenemotion evaluate` end to end at the --quick setting on a tiny corpus built here (2 rooms, one of them in
the test split) with the shipped checkpoints: results.json, RESULTS.md and the plots, sane values in every
table, the same numbers for the same seed, exact pooling over rooms, and the CLI on a folder of meshes."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from scenemotion.completion.inference import COMPLETION_METHODS
from scenemotion.errors import ConfigError, InputFileError
from scenemotion.evaluation import EvalSettings, aggregate, corpus_rooms, evaluate_room, folder_rooms, run_evaluation
from scenemotion.evaluation.anchors_table import VARIANTS
from scenemotion.evaluation.motion_table import MIN_ACTION_FRAMES, add_by_label
from scenemotion.evaluation.stats import PhysicalSums, RunningGaussian, StageTimer
from scenemotion.metrics import contact, gaussian_fit, non_collision

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def corpus(tiny_corpus) -> tuple[Path, Path]:
    """(corpus folder, scene cache): the session's tiny corpus (conftest.py)."""
    return tiny_corpus


@pytest.fixture(scope="module")
def quick_run(corpus, tmp_path_factory):
    corpus_dir, cache = corpus
    out = tmp_path_factory.mktemp("eval_out")
    results = run_evaluation(corpus_rooms(corpus_dir), EvalSettings.quick(), out, cache_root=cache)
    return results, out


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_quick_evaluation_writes_results_markdown_and_plots(quick_run) -> None:
    results, out = quick_run
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["table3"]["rows"] == json.loads(json.dumps(results["table3"]["rows"]))
    for name in ("anchor_clusters.png", "penetration.png", *(f"paths_{r['room_id']}.png" for r in results["rooms"])):
        data = (out / "plots" / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name
    md = (out / "RESULTS.md").read_text()
    for title in ("## Table 1", "## Table 2", "## Table 3", "### Supplement: physical plausibility",
                  "## Time per stage"):
        assert title in md
    assert "(paper, PROX)" in md and "112.74" in md and "0.508" in md  # the paper's numbers beside ours
    assert all(r["split"] == "test" for r in results["rooms"]) and results["has_reference"]


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_every_table_has_every_method_with_sane_values(quick_run) -> None:
    results, _ = quick_run
    s = results["settings"]
    t1 = results["table1"]
    assert {(r["method"], r["optimised"]) for r in t1["rows"]} == {(v[0], o) for v in VARIANTS for o in (False, True)}
    ceiling = math.log(min(s["kmeans_k"], s["anchors_per_action"]))
    for r in t1["rows"]:
        assert 0 <= r["anchor_entropy"] <= ceiling + 1e-9 and 0 <= r["position_entropy"] <= ceiling + 1e-9
        # (θ, t, φ) adds the pose to (t, φ): for one clustering the distances can only grow, but each feature
        # set gets its own K-means (10 seeded restarts, optimising squared error, reported as mean distance),
        # so the two are compared with a margin
        assert r["anchor_cluster"] >= 0.9 * r["position_cluster"] and r["position_cluster"] >= 0
        for key in ("non_collision", "contact", "contact_2cm", "sit_over_seat", "lie_over_bed"):
            assert 0 <= r[key] <= 1, key
    assert sum(np.isclose(np.sum(r["mean_cluster_sizes"]), 1.0) for r in t1["rows"]) == len(t1["rows"])

    t2 = results["table2"]
    assert [r["planner"] for r in t2["rows"]] == ["standard", "random", "shared", "neural"]
    standard = t2["rows"][0]
    assert standard["std"] == [0.0] * 5 and standard["length_ratio"] == pytest.approx(1.0)
    assert all(0.8 < r["length_ratio"] < 2 and r["clearance_m"] > 0 for r in t2["rows"])  # smoothing may shorten
    assert t2["human"] is not None and t2["human"]["pairs"] >= 1

    t3 = results["table3"]
    assert [r["method"] for r in t3["rows"]] == list(COMPLETION_METHODS)
    assert t3["pairs"] == s["motion_pairs"] * len(results["rooms"])
    for r in t3["rows"]:
        assert r["fd_wo"] >= 0 and r["fd_w"] >= 0 and r["fd_wo_all"] >= 0
        assert r["apd_wo_all"] > 0 and r["motions"]["wo/all"] == t3["pairs"] * s["motions_per_pair"]
    assert t3["reference"]["fd_train_vs_test"] >= 0 and t3["reference"]["train_frames"] > 0
    for r in t3["rows"]:  # FD by frame label: only labels both sides have, each with enough frames
        assert r["fd_by_action"], r["method"]
        for action, v in r["fd_by_action"].items():
            assert v["fd_wo"] >= 0 and v["fd_w"] >= 0 and min(v["frames_wo"], v["test_frames"]) >= MIN_ACTION_FRAMES
        assert sum(v["frames_wo"] for v in r["fd_by_action"].values()) <= r["frames"]["wo/sub"]
    for cell in [c for r in t3["physical"] for c in (r["wo"], r["w"])] + [t3["reference"]["physical"]]:
        assert 0 < cell["non_collision"] <= 1 and 0 <= cell["contact"] <= 1 and 0 <= cell["contact_2cm"] <= 1
        assert cell["penetration_m"] >= 0 and cell["skate_mps"] >= 0

    stages = results["timings"]
    assert {"anchors", "planning", "completion (ours)", "completion (linear)", "optimisation", "body"} <= set(stages)
    assert all(t["ms_per_unit"] > 0 for t in stages.values())


@pytest.fixture(scope="module")
def folder_run(corpus, tmp_path_factory):
    """The CLI on a folder holding a copy of the corpus test room (mesh, labels, furniture), same seed."""
    from typer.testing import CliRunner

    from scenemotion.cli import app

    corpus_dir, cache = corpus
    room = corpus_rooms(corpus_dir)[0]
    tmp = tmp_path_factory.mktemp("eval_folder")
    rooms = tmp / "rooms"
    rooms.mkdir()
    for src in Path(room.mesh).parent.glob(f"{room.room_id}.*"):
        shutil.copy(src, rooms / src.name)
    out = tmp / "eval"
    run = CliRunner().invoke(app, ["evaluate", "--rooms", str(rooms), "--quick", "--out", str(out), "--cache",
                                   str(cache), "--seed", "0"])
    return run, rooms, out


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_the_same_seed_gives_the_same_numbers_and_another_seed_other_paths(quick_run, folder_run, corpus,
                                                                           tmp_path) -> None:
    """The folder run evaluates the same mesh with the same seed: Tables 1 and 3 (its w/o-reference cells) match
    the corpus run exactly; Table 2 (corpus walks as pairs) is rerun on its own."""
    _, out = quick_run
    run, _, folder_out = folder_run
    assert run.exit_code == 0, run.output
    room = corpus_rooms(corpus[0])[0]
    first = json.loads((out / "rooms" / f"{room.room_id}.part.json").read_text())
    again = json.loads((folder_out / "rooms" / f"{room.room_id}.part.json").read_text())
    assert again["scene_sha256"] == first["scene_sha256"]
    assert again["anchors"] == first["anchors"]
    assert again["motion"]["cells"] == first["motion"]["cells"] and again["motion"]["trace"] == first["motion"]["trace"]
    with np.load(first["stats"]) as a, np.load(again["stats"]) as b:
        shared = [k for k in a.files if not k.startswith("reference")]
        assert shared and set(shared) == set(b.files) and all(np.array_equal(a[k], b[k]) for k in shared)
    paths = lambda seed: evaluate_room(room, EvalSettings.quick(seed=seed, tables=("paths",)),  # noqa: E731
                                       stats_dir=tmp_path, cache_root=corpus[1])["paths"]
    assert json.loads(json.dumps(paths(0))) == first["paths"]
    neural = "Neural Mapper (λ = 3)"
    assert paths(1)["rows"][neural]["std"] != first["paths"]["rows"][neural]["std"]


def test_pooled_statistics_add_up_exactly_over_rooms() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 3)), rng.normal(loc=1.0, size=(25, 3))
    ga, gb = RunningGaussian(), RunningGaussian()
    ga.add(a[:10]), ga.add(a[10:]), gb.add(b)
    ga.merge(RunningGaussian.from_arrays(gb.arrays("room"), "room"))
    mu, cov = gaussian_fit(np.concatenate([a, b]))
    assert ga.n == 65 and np.allclose(ga.fit()[0], mu) and np.allclose(ga.fit()[1], cov)

    labels = np.array(["walk"] * 30 + ["sit"] * 10)  # split by frame label, over two motions
    by_label: dict[str, RunningGaussian] = {}
    add_by_label(by_label, a[:25], labels[:25])
    add_by_label(by_label, a[25:], labels[25:])
    assert sorted(by_label) == ["sit", "walk"] and by_label["walk"].n == 30
    for name in ("walk", "sit"):
        mu, cov = gaussian_fit(a[labels == name])
        assert np.allclose(by_label[name].fit()[0], mu) and np.allclose(by_label[name].fit()[1], cov)

    sdf_a = np.array([[0.1, -0.01, 0.3], [0.5, 0.4, 0.3]])
    sdf_b = np.array([[0.01, 0.2, 0.3]])
    pa, pb = PhysicalSums(), PhysicalSums()
    pa.add(sdf_a, 0.1), pb.add(sdf_b, 0.3)
    v = PhysicalSums.total([pa.to_json(), pb.to_json()]).values()
    both = np.concatenate([sdf_a, sdf_b])
    assert v["non_collision"] == pytest.approx(non_collision(both)) and v["contact"] == pytest.approx(contact(both))
    assert v["contact_2cm"] == pytest.approx(2 / 3) and v["skate_mps"] == pytest.approx(0.2)
    assert v["penetration_m"] == pytest.approx(0.01 / 3 / 3)

    t = StageTimer()
    t.charge("optimisation", 2.0, 4, "motion")
    total = StageTimer.total([t.stages, t.stages])
    assert total["optimisation"]["units"] == 8 and total["optimisation"]["ms_per_unit"] == pytest.approx(500.0)


def test_settings_digest_counts_and_checks() -> None:
    quick = EvalSettings.quick()
    assert quick.digest() == EvalSettings.quick().digest() != EvalSettings().digest()
    assert quick.replace(seed=1).digest() != quick.digest()
    assert quick.anchors_per_action < EvalSettings().anchors_per_action
    n = EvalSettings().with_samples(7)
    assert (n.anchors_per_action, n.paths_per_pair, n.motions_per_pair) == (7, 7, 7)
    assert EvalSettings().with_checkpoints("elsewhere").pipeline.completion.checkpoint_dir == "elsewhere"
    for bad in ({"motions_per_pair": 1}, {"tables": ("anchors", "speed")}, {"opt_pairs": 99}, {"kmeans_k": 0}):
        with pytest.raises(ConfigError):
            EvalSettings(**bad)
    from scenemotion.evaluation.room_eval import FORMAT

    with pytest.raises(ConfigError, match="different evaluation settings"):
        aggregate([{"format": FORMAT, "kind": "room", "settings_digest": "a"},
                   {"format": FORMAT, "kind": "room", "settings_digest": "b"}])
    # a part written by older code lacks measures the pooling reads: refused with what to do, not a KeyError
    with pytest.raises(ConfigError, match="evaluate again into a fresh --out"):
        aggregate([{"format": "scenemotion.evaluation.part/2", "kind": "room", "settings_digest": "a"}])


@pytest.mark.slow  # the default run stays under 10 minutes; CI runs it (make test-slow)
def test_cli_evaluates_a_folder_of_meshes_without_reference(folder_run) -> None:
    run, rooms, out = folder_run
    assert run.exit_code == 0, run.output
    assert [r.room_id for r in folder_rooms(rooms)] == [p.stem for p in rooms.glob("*.ply")]
    results = json.loads((out / "results.json").read_text())
    assert not results["has_reference"] and results["rooms"][0]["split"] == "folder"
    assert all(r["fd_wo"] is None and r["apd_wo_all"] > 0 for r in results["table3"]["rows"])
    assert results["table2"]["human"] is None and results["table3"]["reference"]["physical"] is None
    assert results["table3"]["reference"]["fd_train_vs_test"] is None
    assert results["settings"]["seed"] == 0 and "--quick" in results["command"]
    md = (out / "RESULTS.md").read_text()
    assert "No human reference motion" in md and "a folder of scene meshes" in md
    assert (out / "plots" / "penetration.png").read_bytes().startswith(PNG)


def test_cli_without_a_corpus_says_to_build_one(tmp_path) -> None:
    from typer.testing import CliRunner

    from scenemotion.cli import app

    bad = CliRunner().invoke(app, ["evaluate", "--corpus", str(tmp_path / "nowhere"), "--out", str(tmp_path / "e")])
    assert bad.exit_code == 2 and "make corpus" in bad.output and "Traceback" not in bad.output
    with pytest.raises(InputFileError, match="no scene meshes"):
        folder_rooms(tmp_path)


def _same_numbers(a: Any, b: Any, rel: float = 1e-7) -> bool:
    """Equal structure, keys, strings and integers, and floats within `rel`: FD's covariance products and
    matrix square root round differently with 1 BLAS thread (a Dask worker) than with 2 (this process under
    `make`, OMP_NUM_THREADS=2) — measured 2e-9 relative; with OMP_NUM_THREADS=1 here they are bit-equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same_numbers(a[k], b[k], rel) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_numbers(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=rel, abs=1e-12)
    return type(a) is type(b) and a == b


@pytest.mark.slow
def test_the_evaluate_flow_on_dask_pools_the_same_numbers_and_reruns_from_cache(corpus, quick_run, prefect_server,
                                                                                 tmp_path) -> None:
    from flows.evaluate import run_evaluate

    corpus_dir, cache = corpus
    results, _ = quick_run
    params = dict(rooms="test", corpus=str(corpus_dir), out=str(tmp_path / "eval"), quick=True, cache=str(cache))
    state = run_evaluate(workers=2, **params)
    assert state.is_completed(), state.message
    flowed = json.loads((tmp_path / "eval" / "results.json").read_text())
    for table in ("table1", "table2", "table3"):
        assert _same_numbers(flowed[table]["rows"], json.loads(json.dumps(results[table]["rows"]))), table
    again = run_evaluate(workers=2, **params)
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    with get_client(sync_client=True) as client:
        runs = client.read_task_runs(flow_run_filter=FlowRunFilter(
            id=FlowRunFilterId(any_=[again.state_details.flow_run_id])))
    assert runs and all(r.state.name == "Cached" for r in runs)
