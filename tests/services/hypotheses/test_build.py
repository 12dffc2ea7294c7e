import numpy as np
import pytest

from services.hypotheses.build import (
    build_in_memory,
    build_library,
    build_shard,
    make_grid,
    merge_shards,
    plan_shards,
    shard_dir,
    shard_from_bytes,
    shard_to_bytes,
    unique_rows,
)
from services.hypotheses.chamfer import quantised_dts, symmetric_q
from services.hypotheses.raster import SilhouetteRenderer, contour_points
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
    assert sorted(p.name for p in folder.iterdir()) == ["shard-00000.npz", "shard-00001.npz"]
    # a half-written shard left by a crash is rebuilt, not trusted
    (folder / "shard-00002.npz").write_bytes(b"truncated")
    rest: list[int] = []
    lib = build_library(params, out, workers=1, progress=False, on_shard=rest.append)
    assert rest == [2, 3, 4, 5]
    assert lib.header["build"]["shards_built"] == 4
    assert lib.content_hash == build_in_memory(params).content_hash


def test_every_pose_belongs_to_one_exemplar_near_its_silhouette():
    params = micro_params()
    lib = build_in_memory(params)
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
