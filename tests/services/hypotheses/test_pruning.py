import itertools

import numpy as np
import pytest

from services.body.model import DEFAULT_LIMITS, N_DOF, anatomically_plausible, self_collisions
from services.hypotheses.build import count_poses, params_hash
from services.hypotheses.grid import (
    ARM_LEFT,
    ARM_RIGHT,
    HEAD,
    TORSO_TILT,
    FactorMasks,
    PoseGrid,
    angle_states,
    body_configurations,
    configuration_factors,
)
from services.hypotheses.library import PRESETS, LibraryParams, preset
from services.hypotheses.pruning import (
    ARM_RULES,
    arm_rule_removes,
    coverage,
    coverage_reference,
    fit_occupancy,
    left_arm_joints,
    occupancy_from_dict,
    pruning_masks,
)

PAPER = preset("paper").angle_states()
ARM_STATES = [PAPER[c] for c in ARM_LEFT]


def _deg(*rows):
    return np.deg2rad(np.array(rows, dtype=np.float64))


@pytest.mark.parametrize(
    ("rule", "removed", "kept"),
    [
        # twist 54 with a straight elbow removed; twist -18 (the state nearest 0) and a bent elbow kept
        ("straight_elbow_twist", [4, 0, 54, 0], [[4, 0, -18, 0], [4, 0, 54, 30]]),
        # abduction 48 with the arm straight forward removed; abduction 4 there, and 48 at theta 60, kept
        ("forward_gimbal", [48, 90, -18, 60], [[4, 90, -18, 60], [48, 60, -18, 60]]),
        # the wrist behind the back across the midline removed; a hanging arm and a hand on the belly kept
        ("wrist_across_back", [4, -60, -90, 90], [[4, 0, 0, 0], [4, 30, 54, 120]]),
    ],
)
def test_each_rule_removes_its_pose_and_keeps_the_others(rule, removed, kept):
    assert arm_rule_removes(rule, _deg(removed), ARM_STATES).tolist() == [True]
    assert arm_rule_removes(rule, _deg(*kept), ARM_STATES).tolist() == [False] * len(kept)


def test_redundancy_rules_remove_only_poses_with_the_joints_of_a_kept_one():
    # straight elbow: every twist puts the elbow and wrist at the same place
    twists = _deg(*[[48, 30, psi, 0] for psi in (-90, -54, -18, 18, 54, 90)])
    J = left_arm_joints(twists)
    assert np.allclose(J, J[:1], atol=1e-12)
    # arm straight forward: Rx(phi) Ry(-90) Rz(psi) = Ry(-90) Rz(psi - phi):
    # abduction 48 with twist -18 is abduction 0 with twist -66
    assert np.allclose(left_arm_joints(_deg([48, 90, -18, 60])), left_arm_joints(_deg([0, 90, -66, 60])), atol=1e-12)


def test_wrist_across_back_rule_follows_the_wrist_position():
    arms = _deg(*itertools.product((-40, 4, 92), (-60, 0, 60), (-90, 0, 90), (0, 90)))
    w = left_arm_joints(arms)[:, 2]
    assert np.array_equal(arm_rule_removes("wrist_across_back", arms, ARM_STATES), (w[:, 0] < 0) & (w[:, 1] < 0))


def test_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="unknown pruning step"):
        arm_rule_removes("elbow_backwards", _deg([0, 0, 0, 0]), ARM_STATES)
    with pytest.raises(ValueError, match="distinct names"):
        LibraryParams(pruning=("elbow_backwards",))
    with pytest.raises(ValueError, match="occupancy must be given"):
        LibraryParams(pruning=("learned",))


SMALL = [
    1,
    (0.0, 40.0),
    1,
    (-40.0, 20.0, 120.0),
    (0.0, 90.0),
    (-54.0, -18.0, 60.0),
    (0.0, 150.0),
    (-40.0, 20.0, 120.0),
    (0.0, 90.0),
    (-54.0, -18.0, 60.0),
    (0.0, 150.0),
    (-70.0, 70.0),
    1,
]
"""A small grid where the rules, the collision groups and the masks all bite."""


def _states(specs):
    return [angle_states(s, i, DEFAULT_LIMITS) for i, s in enumerate(specs)]


def _brute_force(states, masks):
    """Every combination of the 12 body angles, filtered with the body model's functions and the masks per factor."""
    idx = np.array(list(itertools.product(*[range(len(s)) for s in states[1:]])), dtype=np.int64)
    P = np.zeros((len(idx), N_DOF))
    for j in range(1, N_DOF):
        P[:, j] = states[j][idx[:, j - 1]]

    def flat(cols, mask):
        sizes = [len(states[c]) for c in cols]
        return mask[np.ravel_multi_index(tuple(idx[:, c - 1] for c in cols), sizes)]

    ok = anatomically_plausible(P) & ~self_collisions(P)
    ok &= flat(TORSO_TILT, masks.tilt) & flat(HEAD, masks.head)
    ok &= flat(ARM_LEFT, masks.left) & flat(ARM_RIGHT, masks.right)
    return {tuple(r) for r in idx[ok]}


def test_pruned_enumeration_equals_brute_force():
    states = _states(SMALL)
    rules = tuple(ARM_RULES)
    masks = pruning_masks(states, rules)
    assert not masks.left.all()  # the rules remove something on this grid
    # and a mask on the tilt and head, as the learned model gives
    masks = FactorMasks(tilt=np.array([True, False]), head=np.array([False, True]), left=masks.left, right=masks.right)
    cfg = body_configurations(states, keep=masks)
    got = {tuple(int(v) for v in r) for r in cfg.states}
    assert got == _brute_force(states, masks)
    assert cfg.n_configs == len(got) > 0
    plain = body_configurations(states)
    assert cfg.n_configs < plain.n_configs
    assert cfg.counts["kept_without_phi"] < cfg.counts["plausible_without_phi"]
    assert "kept_without_phi" not in plain.counts
    with pytest.raises(ValueError, match=r"FactorMasks\.tilt must have shape"):
        body_configurations(states, keep=FactorMasks(np.ones(3, bool), masks.head, masks.left, masks.right))


def test_coverage_is_exact_against_brute_force_over_every_pose():
    specs = list(SMALL)
    specs[0] = 6
    states = _states(specs)
    masks = pruning_masks(states, tuple(ARM_RULES))
    factors = configuration_factors(states, keep=masks)
    cfg = body_configurations(states, keep=masks)
    grid = PoseGrid(states=tuple(states), configs=cfg.states)
    rng = np.random.default_rng(3)
    A = np.zeros((60, N_DOF))
    lo, hi = DEFAULT_LIMITS[:, 0], DEFAULT_LIMITS[:, 1]
    A[:, 1:] = rng.uniform(lo[1:], hi[1:], size=(60, N_DOF - 1))
    A[:, 0] = rng.uniform(-4, 4, 60)  # any heading, unwrapped
    got = coverage(A, states, factors)
    assert np.allclose(got, coverage_reference(A, grid), atol=1e-12)
    # the library's own poses are at distance 0
    own = grid.poses(np.array([0, grid.n_poses // 2, grid.n_poses - 1]))
    assert np.allclose(coverage(own, states, factors), 0.0, atol=1e-12)


def _clip(n, arm_deg, tilt_deg=(5.0, 0.0), head_deg=(0.0, 0.0), right_deg=None):
    a = np.zeros((n, N_DOF))
    a[:, 1:3] = np.deg2rad(tilt_deg)
    a[:, 3:7] = np.deg2rad(arm_deg)
    a[:, 7:11] = np.deg2rad(arm_deg if right_deg is None else right_deg)
    a[:, 11:13] = np.deg2rad(head_deg)
    return a


def _arm_index(deg):
    idx = [int(np.argmin(np.abs(np.rad2deg(s) - d))) for s, d in zip(ARM_STATES, deg, strict=True)]
    return int(np.ravel_multi_index(idx, [len(s) for s in ARM_STATES]))


def test_occupancy_keeps_the_states_of_the_given_clips_only():
    walk = _clip(5, [6, -2, 10, 28])  # nearest states 4, 0, 18, 30
    wave = _clip(3, [130, 10, 20, 100], tilt_deg=(20, 0), head_deg=(0, 10), right_deg=[6, -2, 10, 28])
    occ = fit_occupancy([walk, wave], PAPER)
    kept = set(np.flatnonzero(occ.arm).tolist())
    assert kept == {_arm_index([4, 0, 18, 30]), _arm_index([136, 0, 18, 90])}
    # both arms pooled: the walk's two arms and the wave's right arm
    assert occ.arm_frames[_arm_index([4, 0, 18, 30])] == 2 * 5 + 3
    assert np.flatnonzero(occ.tilt).tolist() == [1 * 3 + 1]  # (15, 0): both clips' bend lies nearest 15 degrees
    assert np.flatnonzero(occ.head).tolist() == [1 * 3 + 1]
    # a clip not given has no say
    alone = fit_occupancy([walk], PAPER)
    assert set(np.flatnonzero(alone.arm).tolist()) == {_arm_index([4, 0, 18, 30])}
    # min_frames drops the wave's arm state (3 frames), a margin of 1 adds the 3^4 neighbourhood (within the grid)
    assert set(np.flatnonzero(fit_occupancy([walk, wave], PAPER, min_frames=4).arm).tolist()) == {
        _arm_index([4, 0, 18, 30])
    }
    wide = fit_occupancy([walk], PAPER, margin=1)
    assert wide.arm.sum() == 3**4  # states (1, 2, 3, 1) and their neighbours, all inside the grid
    # the redundancy rules make the frames canonical: a straight elbow counts for the twist state nearest 0
    straight = _clip(4, [6, -2, 60, 2])
    canon = fit_occupancy([straight], PAPER, rules=("straight_elbow_twist",))
    assert np.flatnonzero(canon.arm).tolist() == [_arm_index([4, 0, -18, 0])]


def test_occupancy_round_trips_and_refuses_other_states():
    occ = fit_occupancy([_clip(2, [6, -2, 10, 28])], PAPER)
    back = occupancy_from_dict(occ.to_dict(), PAPER)
    assert np.array_equal(back.arm, occ.arm) and np.array_equal(back.tilt, occ.tilt)
    with pytest.raises(ValueError, match="fitted on states"):
        occupancy_from_dict(occ.to_dict(), preset("default").angle_states())


def test_tiny_and_default_presets_are_unchanged():
    # the content hashes of main before the pruning (a new parameter left out when unused)
    assert params_hash(PRESETS["tiny"]) == "81c36d9dbf4b1146"
    assert params_hash(PRESETS["default"]) == "fcc2fb184ed4ac1d"
    assert PRESETS["tiny"].factor_masks() is None and "pruning" not in PRESETS["default"].to_dict()


def test_paper_preset_counts_are_within_the_target():
    p = preset("paper")
    assert p.pruning == ("straight_elbow_twist", "forward_gimbal", "wrist_across_back", "learned")
    assert LibraryParams.from_dict(p.to_dict()) == p
    c = count_poses(p)
    assert c["grid"] == 2_040_733_440 and c["plausible"] == 1_513_229_040
    assert c["plausible"] > c["kept"] > c["valid"]
    assert 10_000_000 <= c["valid"] <= 20_000_000
    assert c["valid"] == 17_373_405


def test_packaged_paper_model_is_fitted_on_the_training_clips_only():
    from services.hypotheses.library import PAPER_OCCUPANCY
    from services.io.files import read_json
    from services.scene.synth import read_split

    doc = read_json(PAPER_OCCUPANCY)
    split = read_split()
    assert doc["clips"] == [rel.rsplit("/", 1)[-1] for rel in split["train"]]
    assert not set(doc["clips"]) & {rel.rsplit("/", 1)[-1] for rel in split["benchmark"]}
    assert doc["occupancy"] == preset("paper").occupancy
    assert doc["rules"] == [r for r in preset("paper").pruning if r != "learned"]


def test_packaged_paper_model_refits_from_the_training_clips():
    from services.bench.pruning import fit_document
    from services.hypotheses.library import PAPER_OCCUPANCY
    from services.io.files import read_json
    from services.scene.synth import resolve_data_dir

    data = resolve_data_dir(None)
    if data is None or not (data / "mocap").is_dir():
        pytest.skip("needs the motion-capture clips (<data>/mocap)")
    doc = read_json(PAPER_OCCUPANCY)
    occ = doc["occupancy"]
    again = fit_document(data, preset("paper"), doc["rules"], occ["margin"], occ["min_frames"])
    assert again["occupancy"] == occ
    assert again["frame_counts"] == doc["frame_counts"]


def test_bench_pruning_command_prints_and_writes_the_figures(tmp_path, capsys):
    import argparse
    import json

    from services.cli import bench_pruning
    from services.scene.synth import resolve_data_dir

    data = resolve_data_dir(None)
    if data is None or not (data / "mocap").is_dir():
        pytest.skip("needs the motion-capture clips (<data>/mocap)")
    parser = argparse.ArgumentParser()
    bench_pruning.register_bench(parser.add_subparsers(dest="bench"))
    out = tmp_path / "p.json"
    args = parser.parse_args(["pruning", "--data", str(data), "--preset", "tiny", "--json", str(out)])
    assert args.handler(args) == 0
    text = capsys.readouterr().out
    assert "self-collision" in text and "benchmark" in text
    doc = json.loads(out.read_text())
    assert doc["steps"][-1]["poses"] == count_poses(preset("tiny"))["valid"]
    cov = doc["coverage"]["benchmark"]["pruned_all_frames"]
    assert cov["frames"] > 1000 and 0.0 <= cov["within_5cm"] <= cov["within_10cm"] <= 1.0
