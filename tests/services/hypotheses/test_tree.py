import numpy as np
import pytest

from services.hypotheses.build import _elevation_spacing
from services.hypotheses.matching import match_canvas, match_canvas_brute_force
from services.hypotheses.training import make_samples, pose_index
from services.hypotheses.tree import grid_offsets, match_tree, reach


def test_tree_has_four_levels_over_the_exemplars(tiny_library):
    eset = tiny_library.sets[0]
    lp = np.asarray(eset.level_ptr)
    assert len(lp) == 5 and lp[0] == 0 and lp[-1] == eset.n_nodes
    sizes = np.diff(lp)
    assert np.all(sizes[:-1] < sizes[1:]) and sizes[-1] == eset.n_exemplars
    assert np.array_equal(eset.node_tpl[lp[3] :], np.arange(eset.n_exemplars))
    parents = np.full(eset.n_nodes, -1)
    for n in range(lp[3]):
        kids = eset.children[eset.child_ptr[n] : eset.child_ptr[n + 1]]
        assert len(kids) >= 1
        level = np.searchsorted(lp, n, side="right") - 1
        assert np.all((kids >= lp[level + 1]) & (kids < lp[level + 2]))
        assert np.all(parents[kids] == -1)
        parents[kids] = n
    assert np.all(parents[lp[1] :] >= 0) and np.all(parents[: lp[1]] == -1)
    # a node matches with one of its descendants' templates (its medoid)
    n = 0
    leaves = [n]
    while leaves[0] < lp[3]:
        leaves = [int(k) for m in leaves for k in eset.children[eset.child_ptr[m] : eset.child_ptr[m + 1]]]
    assert eset.node_tpl[n] in {int(eset.node_tpl[k]) for k in leaves}


def test_offsets_and_reach():
    assert grid_offsets(6, 8).tolist() == [0]
    from services.hypotheses.tree import as_radii

    assert as_radii(3) == (3, 3) and as_radii((2, 9)) == (2, 9)
    assert grid_offsets(17, 8).tolist() == [-16, -8, 0, 8, 16]
    assert reach(6, (8, 4, 2, 1)) == 7 and reach(17, (8, 4, 2, 1)) == 23


@pytest.fixture(scope="module")
def samples(tiny_library):
    index = pose_index(tiny_library.grid)
    eset = tiny_library.sets[0]
    return make_samples(tiny_library, eset, index, 30, seed=424242, spacing=_elevation_spacing(tiny_library.params))


def test_untrimmed_tree_traversal_equals_brute_force(tiny_library, samples):
    eset = tiny_library.sets[0]
    p = tiny_library.params
    for s in samples[:3]:
        m = match_tree(
            s.canvas.dt,
            s.canvas.centre,
            s.canvas.radius,
            eset.level_ptr,
            eset.node_tpl,
            eset.child_ptr,
            eset.children,
            eset.tpl_ptr,
            eset.tpl_pts,
            np.full(4, np.inf),
            p.level_steps_px,
            p.tau_px,
            n_best=eset.n_exemplars,
            positions_per_node=0,
        )
        b = match_canvas_brute_force(s.canvas, tiny_library, n_best=eset.n_exemplars)
        assert len(m.exemplars) == len(b.exemplars) == eset.n_exemplars
        order_m, order_b = np.argsort(m.exemplars), np.argsort(b.exemplars)
        assert np.allclose(m.scores[order_m], b.scores[order_b])


def test_trained_tree_recalls_the_brute_force_best_and_the_true_exemplar(tiny_library, samples):
    hits, true_tree, true_brute, work_tree, work_brute = [], [], [], [], []
    for s in samples:
        m = match_canvas(s.canvas, tiny_library, n_best=300)
        b = match_canvas_brute_force(s.canvas, tiny_library, n_best=300)
        hits.append(np.isin(b.exemplars[:10], m.exemplars).mean())
        true_tree.append(s.true_leaf in m.exemplars)
        true_brute.append(s.true_leaf in b.exemplars)
        work_tree.append(m.evaluations)
        work_brute.append(b.evaluations)
    assert np.mean(hits) >= 0.9
    assert np.mean(true_tree) >= 0.85 and np.mean(true_tree) >= np.mean(true_brute) - 0.1
    assert np.mean(work_tree) < 0.5 * np.mean(work_brute)


def test_training_header_records_thresholds_and_held_out_recall(tiny_library):
    info = tiny_library.sets[0].info
    thr = info["thresholds_px"]
    assert len(thr) == 4 and all(0 < t < tiny_library.params.tau_px for t in thr[:3]) and thr[3] == float("inf")
    assert info["training"]["n"] == tiny_library.params.n_train
    assert info["validation"]["true_leaf_recall"] >= 0.9


@pytest.mark.parametrize("positions_per_node", [1, 2])
def test_compiled_traversal_equals_the_numpy_reference(tiny_library, samples, positions_per_node):
    from services.hypotheses.tree import match_tree_reference

    eset = tiny_library.sets[0]
    p = tiny_library.params
    for s in samples[:10]:
        for scale in (1.0, 0.8):
            args = (
                s.canvas.dt,
                s.canvas.centre,
                s.canvas.radius,
                eset.level_ptr,
                eset.node_tpl,
                eset.child_ptr,
                eset.children,
                eset.tpl_ptr,
                eset.tpl_pts,
                np.asarray(eset.thresholds) * scale,
                p.level_steps_px,
                p.tau_px,
                50,
                20000,
                positions_per_node,
            )
            a, b = match_tree(*args), match_tree_reference(*args)
            assert np.array_equal(a.exemplars, b.exemplars) and np.allclose(a.scores, b.scores)
            assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)
            assert (a.evaluations, a.nodes_visited) == (b.evaluations, b.nodes_visited)


def test_match_tree_refuses_arrays_that_are_no_tree_over_the_templates(tiny_library):
    eset = tiny_library.sets[0]
    p = tiny_library.params
    dt = np.zeros((120, 100), np.float32)
    lp, children = np.asarray(eset.level_ptr), np.array(eset.children)

    def run(**change):
        arrays = dict(
            level_ptr=lp,
            node_tpl=eset.node_tpl,
            child_ptr=eset.child_ptr,
            children=children,
            tpl_ptr=eset.tpl_ptr,
            tpl_pts=eset.tpl_pts,
            thresholds=eset.thresholds,
        )
        arrays.update(change)
        a = arrays
        return match_tree(
            dt,
            (50, 60),
            8,
            a["level_ptr"],
            a["node_tpl"],
            a["child_ptr"],
            a["children"],
            a["tpl_ptr"],
            a["tpl_pts"],
            a["thresholds"],
            p.level_steps_px,
            p.tau_px,
            10,
        )

    assert len(run().exemplars) <= 10
    skipped = children.copy()
    skipped[0] = lp[3]  # a root's child on the leaf level
    with pytest.raises(ValueError, match="the children of each level but the last must be nodes of the next level"):
        run(children=skipped)
    twice = children.copy()
    twice[1] = twice[0]
    with pytest.raises(ValueError, match="more than one parent"):
        run(children=twice)
    node_tpl = np.array(eset.node_tpl)
    node_tpl[-1] = eset.n_exemplars
    with pytest.raises(ValueError, match="node_tpl must name existing templates"):
        run(node_tpl=node_tpl)
    with pytest.raises(ValueError, match="need 4 thresholds and 4 steps"):
        run(thresholds=eset.thresholds[:3])
    with pytest.raises(ValueError, match="level_ptr must rise from 0 to the number of nodes"):
        run(level_ptr=lp[::-1].copy())
    with pytest.raises(ValueError, match="child_ptr must hold one more"):
        run(child_ptr=np.asarray(eset.child_ptr)[:-1])
