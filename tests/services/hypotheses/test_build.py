import numpy as np
import pytest

from services.hypotheses.build import (
    CHAIN_TAUS,
    build_in_memory,
    build_shard,
    count_poses,
    make_grid,
    merge_shards,
    plan_build,
    plan_shards,
    shard_name,
    unique_rows,
)
from services.hypotheses.chamfer import quantised_dts, symmetric_q
from services.hypotheses.library import LibraryParams, load_library, preset
from services.hypotheses.pool import build_library
from services.hypotheses.raster import SilhouetteRenderer, contour_points
from services.hypotheses.shards import (
    node_path,
    prepare_folder,
    read_build,
    shard_dir,
    shard_from_bytes,
    shard_to_bytes,
    write_library,
    write_merge,
    write_shard,
)
from services.io.library import read_header
from tests.services.hypotheses.conftest import micro_params


def test_unique_rows_matches_numpy(rng):
    rows = rng.integers(0, 3, size=(300, 5)).astype(np.uint8)
    first, item = unique_rows(rows)
    assert np.array_equal(rows[first][item], rows)
    assert len(first) == len(np.unique(rows, axis=0)) and np.all(np.diff(first) > 0)


def test_shards_and_merge_equal_a_single_build_and_a_parallel_build(tmp_path):
    params = micro_params()
    single = build_library(params, tmp_path / "single.ptlib", workers=1, progress=False)
    grid = make_grid(params)
    specs = plan_shards(params, grid.n_poses)
    assert len(specs) == 6 and {s.elevation_index for s in specs} == {0, 1}
    # shards built in any order, through their byte form (as a task queue would carry them)
    done = {s.index: shard_from_bytes(shard_to_bytes(build_shard(params, grid, s))) for s in reversed(specs)}
    header, _ = merge_shards(params, grid, [done[s.index] for s in specs])
    assert header["content_hash"] == single.content_hash
    parallel = build_library(params, tmp_path / "parallel.ptlib", workers=2, progress=False)
    assert parallel.content_hash == single.content_hash
    assert build_in_memory(params).content_hash == single.content_hash
    assert not shard_dir(tmp_path / "single.ptlib", params).exists()


def test_an_interrupted_build_resumes_from_its_shards(tmp_path):
    params = micro_params()
    out = tmp_path / "lib.ptlib"
    seen: list[int] = []

    def stop_after_two(index: int) -> None:
        seen.append(index)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        build_library(params, out, workers=1, progress=False, on_shard=stop_after_two)
    assert not out.exists()
    folder = shard_dir(out, params)
    assert sorted(p.name for p in folder.iterdir()) == ["build.json", "shard-00000.npz", "shard-00001.npz"]
    # a half-written shard left by a crash is rebuilt, not trusted
    (folder / "shard-00002.npz").write_bytes(b"truncated")
    rest: list[int] = []
    lib = build_library(params, out, workers=1, progress=False, on_shard=rest.append)
    assert rest == [2, 3, 4, 5]
    assert lib.header["build"]["shards_built"] == 4
    assert lib.content_hash == build_in_memory(params).content_hash


def test_every_pose_belongs_to_one_exemplar_near_its_silhouette():
    params = micro_params()
    check_exemplars(build_in_memory(params), params)


def check_exemplars(lib, params):
    """Every pose in exactly one exemplar, within the flat merge's distance of its silhouette."""
    renderer = SilhouetteRenderer(n_eta=params.mesh[0], n_omega=params.mesh[1])
    for eset in lib.sets:
        P = lib.n_poses
        assert np.array_equal(np.sort(np.asarray(eset.members)), np.arange(P))
        ex_of = np.repeat(np.arange(eset.n_exemplars), np.diff(eset.member_ptr))
        assert np.array_equal(np.asarray(eset.pose_exemplar)[np.asarray(eset.members)], ex_of)
        assert np.all(np.asarray(eset.pose_exemplar)[eset.ex_pose] == np.arange(eset.n_exemplars))
        view = eset.view
        masks = renderer.silhouettes(view, lib.poses(np.arange(P)))
        ptr, pts = contour_points(masks, view.cx, view.cy)
        dts = quantised_dts(ptr, pts, np.arange(P), view.cx, view.cy, view.width, view.height, params.cluster_dt_cap_px)
        d = np.array(
            [
                symmetric_q(dts, ptr, pts, int(p), int(eset.ex_pose[k]), int(p), int(eset.ex_pose[k]), view.cx, view.cy)
                for k in range(eset.n_exemplars)
                for p in eset.members_of(k)
            ]
        )
        # within tau of the shard leader, which is within tau of the exemplar (chamfer is no metric: no hard 2 tau)
        assert d.max() <= 3 * params.exemplar_tau_px and d.mean() <= params.exemplar_tau_px
        assert eset.n_exemplars < P
        # the reference point: the torso centre, in the exemplar's bounding box
        k = 0
        t = np.asarray(eset.tpl_pts[eset.tpl_ptr[k] : eset.tpl_ptr[k + 1]])
        assert np.all(t + eset.ex_ref[k] >= 0) and np.any(t + eset.ex_ref[k] == 0)


def tiny_tree(**overrides: object) -> LibraryParams:
    """The tiny preset cut into 8 shards, merged by a tree of groups of 3 (3 groups, then the final merge);
    fewer training samples (the thresholds are not what these tests are about)."""
    d = preset("tiny").to_dict()
    d.update({"shard_poses": 500, "merge_fanout": 3, "n_train": 100, "n_validate": 0, **overrides})
    return LibraryParams.from_dict(d)


def test_the_merge_plan_is_a_tree_over_every_shard():
    params = micro_params(merge_fanout=2, shard_poses=100)
    plan = plan_build(params, 1000)  # 10 shards per set: 5 groups, then 3, then 2, final of 2
    assert len(plan.shards) == 20
    assert [len(level) for level in plan.levels] == [10, 6, 4]
    for e in range(2):
        mine = [m for m in plan.merges if m.elevation_index == e]
        names = {shard_name(s.index) for s in plan.shards if s.elevation_index == e} | {m.name for m in mine}
        consumed = [n for m in mine for n in m.inputs] + list(plan.finals[e])
        # every shard and every group is the input of exactly one merge
        assert sorted(consumed) == sorted(names)
        assert all(1 <= len(m.inputs) <= 2 for m in mine) and len(plan.finals[e]) == 2
    done: set[str] = {shard_name(s.index) for s in plan.shards}
    for m in plan.merges:  # in order, every group's inputs come before it
        assert set(m.inputs) <= done
        done.add(m.name)
    # at most merge_fanout shards per set: one merge, as before the tree merge
    assert plan_build(micro_params(), 400).merges == ()
    paper = plan_build(preset("paper"), 1_143_577_980)
    assert len(paper.shards) == 2 * 5718 and [len(level) for level in paper.levels] == [2 * 358, 2 * 23, 2 * 2]
    assert [len(f) for f in paper.finals] == [2, 2]
    assert count_poses(preset("tiny"))["valid"] == make_grid(preset("tiny")).n_poses


def test_a_tree_merge_gives_a_valid_library_the_same_however_it_is_run(tmp_path):
    params = tiny_tree()
    grid = make_grid(params)
    plan = plan_build(params, grid.n_poses)
    assert len(plan.shards) == 8 and [len(level) for level in plan.levels] == [3]
    reference = build_in_memory(params)
    check_exemplars(reference, params)
    eset = reference.header["elevation_sets"][0]
    assert eset["max_hops_px"] <= CHAIN_TAUS * params.exemplar_tau_px
    assert eset["n_final_merge_inputs"] == 3
    # the flat merge of the same shards: other leaders, a few fewer exemplars
    flat = build_in_memory(tiny_tree(merge_fanout=8))
    assert flat.header["elevation_sets"][0]["n_final_merge_inputs"] == 8
    assert flat.n_exemplars <= reference.n_exemplars <= 1.1 * flat.n_exemplars
    # a pool of 2 processes
    pooled = build_library(params, tmp_path / "pooled.ptlib", workers=2, progress=False)
    assert pooled.content_hash == reference.content_hash
    assert pooled.header["build"]["merge_groups_built"] == 3
    # the steps one by one, shards and groups in reverse order (as workers might finish them)
    folder = tmp_path / "steps"
    prepare_folder(params, folder, grid.n_poses)
    for spec in reversed(plan.shards):
        assert write_shard(folder, spec.index)
    assert not write_shard(folder, 0)  # already there: a redelivered task changes nothing
    for m in reversed(plan.merges):
        assert write_merge(folder, m.index)
    header = write_library(folder, tmp_path / "steps.ptlib")
    assert header["content_hash"] == reference.content_hash
    assert not folder.exists()
    assert load_library(tmp_path / "steps.ptlib").content_hash == reference.content_hash


def test_the_merge_fanout_changes_nothing_while_one_merge_takes_every_shard():
    a, b = build_in_memory(tiny_tree(merge_fanout=8)), build_in_memory(tiny_tree(merge_fanout=64))
    assert a.content_hash != b.content_hash  # the parameters differ (and are stored)
    for x, y in zip(a.sets, b.sets, strict=True):
        assert np.array_equal(x.members, y.members) and np.array_equal(x.tpl_pts, y.tpl_pts)
        assert np.array_equal(x.pose_exemplar, y.pose_exemplar)
        # the thresholds are not covered by the content hash; training sums in another order by 1e-9
        assert np.allclose(x.thresholds, y.thresholds, rtol=1e-6)


def test_a_resumed_tree_build_redoes_only_the_missing_units(tmp_path):
    params = tiny_tree()
    out = tmp_path / "lib.ptlib"
    first = build_library(params, out, workers=1, progress=False, keep_shards=True)
    folder = shard_dir(out, params)
    plan = plan_build(params, first.n_poses)
    gone = [node_path(folder, shard_name(5)), node_path(folder, plan.merges[1].name)]
    for p in gone:
        p.unlink()
    before = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.npz")}
    again = build_library(params, out, workers=1, progress=False, keep_shards=True)
    build = read_header(out)["build"]  # load_library caches by path and content hash: same object, old header
    assert build["shards_built"] == 1 and build["merge_groups_built"] == 1
    assert {p.name: p.stat().st_mtime_ns for p in folder.glob("*.npz") if p.name in before} == before
    assert all(p.exists() for p in gone)
    assert again.content_hash == first.content_hash


def test_a_shard_folder_of_other_parameters_is_refused(tmp_path):
    prepare_folder(micro_params(), tmp_path / "f", 400)
    with pytest.raises(ValueError, match="holds the shards of another build"):
        prepare_folder(micro_params(seed=1), tmp_path / "f", 400)
    with pytest.raises(ValueError, match="another build than these parameters"):
        read_build(tmp_path / "f", expect=micro_params(seed=1))
