"""Finding the body's joints in a capture skeleton by its structure, whatever the joints are called.

Every exporter names joints its own way, and the same word means different bones: in 3ds Max /
MotionBuilder files ``LeftShoulder`` is the upper arm (after ``LeftCollar``), in Mixamo's and
CMU's it is the clavicle (before ``LeftArm``). So the skeleton's tree decides which joint is which,
and names only settle what the tree leaves open:

1. **Limbs.** Arms and legs are the *mirrored pairs*: two children of one joint whose subtrees
   have the same shape (the same tree of children, end sites included) and about the same length
   (within 30 %). The two longest pairs that do not lie inside one another are the limbs; the
   legs branch from the joint nearer the root (the pelvis), the arms from the upper spine (the
   chest). Where neither branch joint lies above the other, the arms' is the one with a further
   branch (the neck); where both branch from one joint, the names' arm and leg words decide.
2. **Chains.** Each limb's chain follows, from the joint where it branches off, the child reaching
   farthest (by bone length), so fingers and toes do not divert it; joints at the same place as the
   previous one (zero-length bones, such as CMU's ``LeftFingerBase``) are merged into it, and joints
   named ``twist`` or ``roll`` are never chosen.
3. **Arm joints.** The wrist is the first joint (third along the chain or later) where the chain
   branches into fingers, or without fingers the last joint before the end site; the elbow is the
   joint before the wrist, the shoulder the joint before the elbow, and whatever precedes the
   shoulder is the clavicle (optional). A name that says wrist/hand, elbow/forearm or upper arm
   (:data:`JOINT_ALIASES`, never the ambiguous ``shoulder``) overrides the rule where it names a
   joint of the chain in a consistent order (a hand with a single finger chain does not branch).
4. **Leg joints.** Thigh and shin are the two consecutive bones of the leg chain with the largest
   summed length: hip, knee and ankle are their joints, the toe the next joint (or end site);
   names of :data:`JOINT_ALIASES` override as for the arms.
5. **Head.** The chest's remaining child reaching farthest starts the head chain. The neck is the
   first joint of it named ``neck``, else its first joint (else the chest, where the head hangs
   directly from it); the head the joint named ``head`` (not a head *top* or *end*), else the last
   joint before the end site; the head top the farthest end site below the head.
6. **Left and right.** The names of mirrored joints decide when they differ by a side word only
   (``Left``/``Right``, ``L``/``R`` anywhere: ``LeftArm``, ``UpperArm_L``, ``lhumerus``,
   ``Bip01 L UpperArm``). Otherwise the geometry does, frame by frame: up is the direction from
   the hips to the shoulders, forward the way the feet point (ankle to toe) and the knees bend,
   left is up x forward; the chain whose shoulder (hip) lies on that side on average is the left
   one. A skeleton whose names do not say and whose feet and knees do not show the facing
   (no toes, straight legs) is refused.

A skeleton without two such pairs, or whose arms, legs or head cannot be placed, is refused with
a :class:`ValueError` naming the joints it has. All lengths are medians over frames and all
thresholds relative, so the rules hold in any unit and axis convention.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

JOINT_ALIASES: dict[str, tuple[str, ...]] = {
    "shoulder": ("upperarm", "uparm", "arm", "humerus"),
    "elbow": ("lowerarm", "lowarm", "forearm", "radius", "elbow"),
    "wrist": ("wrist", "hand"),
    "hip": ("upperleg", "upleg", "femur", "thigh", "hip"),
    "knee": ("lowerleg", "lowleg", "leg", "tibia", "calf", "shin", "knee"),
    "ankle": ("foot", "ankle"),
    "toe": ("toes", "toebase", "toe"),
}
"""Base names that name a sided joint: a file's name matches with a side word (``l``/``left``,
``r``/``right``) before or after it, separated or not (``UpperArm_L``, ``LeftArm``, ``lhumerus``).
``shoulder`` is deliberately absent: it is the clavicle in some namings and the upper arm in others."""

SIDE_WORDS: tuple[tuple[str, str], ...] = (("left", "right"), ("l", "r"))
"""Pairs of words whose swap turns a left joint's name into its mirror's."""

_HELPER = re.compile(r"twist|roll")
_NOT_HEAD = re.compile(r"end|top|nub|site|tip")
_ARM_WORDS = re.compile(r"arm|hand|wrist|elbow|clavicle|collar|humerus|radius|shoulder|finger|thumb")
_LEG_WORDS = re.compile(r"leg|thigh|knee|foot|ankle|toe|femur|tibia|calf|shin")
_COINCIDENT = 0.02
"""A bone shorter than this fraction of the skeleton's median bone joins its two ends into one."""
_PAIR_RATIO = 0.7
"""Mirrored limbs differ in length by less than this factor."""
_LIMB_RATIO = 0.4
"""The second limb pair reaches at least this fraction of the first's length (fingers and eyes do not)."""
_SIDE_CONFIDENCE = 0.3
"""Geometry decides left from right only where its averaged cosine (see ``_geometric_side``) is beyond this."""


def clean_name(name: str) -> str:
    """A joint name without namespace or path (``mixamorig:LeftArm`` -> ``leftarm``), lower case."""
    return name.split(":")[-1].split("|")[-1].lower()


def _alias_regex(bases: tuple[str, ...]) -> re.Pattern[str]:
    side = r"(?:l|left|r|right)"
    base = "(?:" + "|".join(bases) + ")"
    return re.compile(rf"^{side}[_\.\- ]?{base}$|^{base}[_\.\- ]?{side}$")


_ALIAS_RE = {role: _alias_regex(bases) for role, bases in JOINT_ALIASES.items()}


@dataclass(frozen=True)
class _Tree:
    names: tuple[str, ...]
    clean: tuple[str, ...]
    parents: tuple[int, ...]
    children: tuple[tuple[int, ...], ...]
    length: FloatArray
    """(J,) median length of the bone from each joint's parent (0 for roots)."""
    reach: FloatArray
    """(J,) the longest path from each joint down to an end site, along bones."""
    coincident: NDArray[np.bool_]
    """(J,) whether a joint lies where its parent does."""
    order: tuple[int, ...]
    """Every joint after its parent."""

    def subtree(self, j: int) -> set[int]:
        out, stack = set(), [j]
        while stack:
            k = stack.pop()
            out.add(k)
            stack.extend(self.children[k])
        return out

    def is_ancestor(self, a: int, b: int) -> bool:
        """Whether ``a`` lies above ``b`` (strictly)."""
        while b >= 0:
            b = self.parents[b]
            if b == a:
                return True
        return False

    def farthest_child(self, j: int, avoid: set[int] | None = None) -> int | None:
        cands = [c for c in self.children[j] if avoid is None or c not in avoid]
        if not cands:
            return None
        return max(cands, key=lambda c: self.length[c] + self.reach[c])

    def main_chain(self, j: int) -> list[int]:
        """``j`` and the joints below it along the farthest-reaching child, to an end site."""
        out = [j]
        while (c := self.farthest_child(out[-1])) is not None:
            out.append(c)
        return out

    def merged(self, chain: list[int]) -> list[list[int]]:
        """The chain in groups: each joint with the coincident joints that follow it."""
        groups = [[chain[0]]]
        for k in chain[1:]:
            if self.coincident[k]:
                groups[-1].append(k)
            else:
                groups.append([k])
        return groups

    def farthest_leaf(self, j: int) -> int:
        return self.main_chain(j)[-1]


def _tree(names: tuple[str, ...], parents: tuple[int, ...], positions: FloatArray) -> _Tree:
    J = len(parents)
    children: list[list[int]] = [[] for _ in range(J)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    length = np.zeros(J)
    for j, p in enumerate(parents):
        if p >= 0:
            length[j] = float(np.median(np.linalg.norm(positions[:, j] - positions[:, p], axis=1)))
    nonzero = length[length > 0]
    tol = _COINCIDENT * (float(np.median(nonzero)) if nonzero.size else 1.0)
    order: list[int] = []
    stack = [j for j, p in enumerate(parents) if p < 0]
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(children[k])
    reach = np.zeros(J)
    for k in reversed(order):
        reach[k] = max((length[c] + reach[c] for c in children[k]), default=0.0)
    return _Tree(
        names=tuple(names),
        clean=tuple(clean_name(n) for n in names),
        parents=tuple(parents),
        children=tuple(tuple(c) for c in children),
        length=length,
        reach=reach,
        coincident=length < tol,
        order=tuple(order),
    )


def _signatures(tree: _Tree) -> list[str]:
    """The shape of each joint's subtree as a string: equal strings, equal trees of children."""
    sig = [""] * len(tree.parents)
    for k in reversed(tree.order):
        sig[k] = "(" + "".join(sorted(sig[c] for c in tree.children[k])) + ")"
    return sig


@dataclass(frozen=True)
class _Pair:
    node: int
    a: int
    b: int
    reach: float


def _mirrored_pairs(tree: _Tree) -> list[_Pair]:
    sig = _signatures(tree)
    pairs = []
    for n, kids in enumerate(tree.children):
        groups: dict[str, list[int]] = defaultdict(list)
        for c in kids:
            groups[sig[c]].append(c)
        for g in groups.values():
            if len(g) != 2:
                continue
            ra, rb = (tree.length[c] + tree.reach[c] for c in g)
            if min(ra, rb) > _PAIR_RATIO * max(ra, rb):
                pairs.append(_Pair(n, g[0], g[1], float(min(ra, rb))))
    return sorted(pairs, key=lambda p: -p.reach)


def _has_other_branch(tree: _Tree, pair: _Pair) -> bool:
    return any(c not in (pair.a, pair.b) for c in tree.children[pair.node])


def _limbs(tree: _Tree, where: str) -> tuple[_Pair, _Pair]:
    """The arms' and the legs' pair."""
    pairs = _mirrored_pairs(tree)
    if not pairs:
        raise ValueError(f"{where}: cannot find the arms and legs: no two mirrored limb chains in the skeleton")
    first = pairs[0]
    inside = tree.subtree(first.a) | tree.subtree(first.b)
    second = next(
        (
            p
            for p in pairs[1:]
            if p.node not in inside
            and first.node not in (tree.subtree(p.a) | tree.subtree(p.b))
            and p.reach > _LIMB_RATIO * first.reach
        ),
        None,
    )
    if second is None:
        raise ValueError(
            f"{where}: cannot find the arms and legs: only one pair of mirrored limbs "
            f"({tree.names[first.a]}, {tree.names[first.b]})"
        )
    if tree.is_ancestor(first.node, second.node):
        return second, first
    if tree.is_ancestor(second.node, first.node):
        return first, second
    if first.node != second.node:
        a, b = _has_other_branch(tree, first), _has_other_branch(tree, second)
        if a != b:
            return (first, second) if a else (second, first)
    words = []
    for p in (first, second):
        names = [tree.clean[k] for c in (p.a, p.b) for k in tree.subtree(c)]
        words.append(sum(bool(_ARM_WORDS.search(n)) - bool(_LEG_WORDS.search(n)) for n in names))
    if words[0] != words[1]:
        return (first, second) if words[0] > words[1] else (second, first)
    raise ValueError(
        f"{where}: cannot tell the arms from the legs among {tree.names[first.a]}, {tree.names[first.b]}, "
        f"{tree.names[second.a]} and {tree.names[second.b]}"
    )


def _named(tree: _Tree, groups: list[list[int]], role: str, lo: int, hi: int, last: bool = False) -> int | None:
    """Index in ``groups[lo:hi]`` of the first (or last) group holding a joint named as ``role``."""
    hits = [i for i in range(lo, min(hi, len(groups))) if any(_ALIAS_RE[role].match(tree.clean[k]) for k in groups[i])]
    if not hits:
        return None
    return hits[-1] if last else hits[0]


def _pick(tree: _Tree, group: list[int], role: str | None = None) -> int:
    """The joint of a coincident group that stands for it: one named as ``role``, else the first."""
    if role is not None:
        for k in group:
            if _ALIAS_RE[role].match(tree.clean[k]):
                return k
    return group[0]


def _helper(tree: _Tree, group: list[int]) -> bool:
    return all(_HELPER.search(tree.clean[k]) for k in group)


def _step_back(tree: _Tree, groups: list[list[int]], i: int) -> int:
    """The nearest group before ``i`` that is not a twist or roll helper (-1 if none)."""
    i -= 1
    while i >= 0 and _helper(tree, groups[i]):
        i -= 1
    return i


def _arm(tree: _Tree, base: int, where: str) -> dict[str, int]:
    groups = tree.merged(tree.main_chain(base))
    n = len(groups)

    def branches(i: int) -> int:
        members = set(groups[i])
        return len(
            {c for k in groups[i] for c in tree.children[k] if c not in members and not _HELPER.search(tree.clean[c])}
        )

    real = [i for i in range(n) if any(tree.children[k] for k in groups[i])]
    w = _named(tree, groups, "wrist", 2, n)
    if w is None:
        w = next((i for i in range(2, n) if branches(i) >= 2 and not _helper(tree, groups[i])), None)
    if w is None and real:
        w = real[-1]
    if w is None or w < 2:
        raise ValueError(f"{where}: the arm from {tree.names[base]} has too few joints for shoulder, elbow and wrist")
    e = _named(tree, groups, "elbow", 1, w, last=True)
    if e is None:
        e = _step_back(tree, groups, w)
    s = _named(tree, groups, "shoulder", 0, e, last=True)
    if s is None:
        s = _step_back(tree, groups, e)
    if s < 0:
        raise ValueError(f"{where}: the arm from {tree.names[base]} has too few joints for shoulder, elbow and wrist")
    wrist = _pick(tree, groups[w], "wrist")
    return {
        "shoulder": _pick(tree, groups[s], "shoulder"),
        "elbow": _pick(tree, groups[e], "elbow"),
        "wrist": wrist,
        "hand_tip": tree.farthest_leaf(wrist),
    }


def _leg(tree: _Tree, base: int, where: str) -> dict[str, int]:
    groups = [g for g in tree.merged(tree.main_chain(base)) if not _helper(tree, g)]
    n = len(groups)
    if n < 4:
        raise ValueError(f"{where}: the leg from {tree.names[base]} has too few joints for hip, knee, ankle and toe")
    bone = [float(tree.length[groups[i + 1][0]]) for i in range(n - 1)]
    h = max(range(n - 3), key=lambda i: bone[i] + bone[i + 1])
    roles = ("hip", "knee", "ankle", "toe")
    idx = [h, h + 1, h + 2, h + 3]
    named = [i for role in roles if (i := _named(tree, groups, role, 0, n)) is not None]
    if len(named) == len(roles) and all(a < b for a, b in pairwise(named)):
        idx = named
    return {role: _pick(tree, groups[i], role) for role, i in zip(roles, idx, strict=True)}


def _head(tree: _Tree, arms: _Pair, legs: _Pair, where: str) -> dict[str, int]:
    avoid = tree.subtree(arms.a) | tree.subtree(arms.b) | tree.subtree(legs.a) | tree.subtree(legs.b)
    node, below = arms.node, -1
    while node >= 0:
        start = tree.farthest_child(node, avoid | {below})
        if start is not None:
            break
        node, below = tree.parents[node], node
    else:
        raise ValueError(f"{where}: cannot find the head: nothing branches from the spine but the limbs")
    groups = tree.merged(tree.main_chain(start))
    real = [i for i in range(len(groups)) if any(tree.children[k] for k in groups[i])]
    flat = [k for g in groups for k in g]
    neck = next((k for k in flat if "neck" in tree.clean[k]), None)
    if neck is None:
        neck = start if len(real) > 1 else node
    after = flat[flat.index(neck) :] if neck in flat else flat
    head = next((k for k in after if "head" in tree.clean[k] and not _NOT_HEAD.search(tree.clean[k])), None)
    if head is None:
        head = groups[real[-1]][0] if real else start
    return {"neck": neck, "head": head, "head_top": tree.farthest_leaf(head)}


def _side_vote(a: str, b: str) -> int:
    """+1 where name ``a`` is the left mirror of ``b``, -1 the other way round, 0 where names say nothing."""

    def mirrors(x: str, y: str, left: str, right: str) -> bool:
        i = x.find(left)
        while i >= 0:
            if x[:i] + right + x[i + len(left) :] == y:
                return True
            i = x.find(left, i + 1)
        return False

    for left, right in SIDE_WORDS:
        if mirrors(a, b, left, right):
            return 1
        if mirrors(b, a, left, right):
            return -1
    return 0


def _name_side(tree: _Tree, pair: _Pair) -> int:
    ca, cb = tree.main_chain(pair.a), tree.main_chain(pair.b)
    return int(np.sign(sum(_side_vote(tree.clean[x], tree.clean[y]) for x, y in zip(ca, cb, strict=False))))


def _unit(v: FloatArray) -> FloatArray:
    out: FloatArray = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    return out


def _facing(
    positions: FloatArray, arms: tuple[dict[str, int], dict[str, int]], legs: tuple[dict[str, int], ...]
) -> tuple[FloatArray, FloatArray]:
    """Up and forward ``(F, 3)`` each from the hips, shoulders, knees and feet (any axis convention).

    Up runs from the hip-joint centre to the shoulder centre; forward is the way the feet point
    (ankle to toe) plus the way the knees bend (the knee's offset from the hip-ankle line), both
    taken across up and relative to the bones' lengths. Forward is zero where neither says anything.
    """
    P = positions
    hips = 0.5 * (P[:, legs[0]["hip"]] + P[:, legs[1]["hip"]])
    shoulders = 0.5 * (P[:, arms[0]["shoulder"]] + P[:, arms[1]["shoulder"]])
    up = _unit(shoulders - hips)
    fwd = np.zeros_like(up)
    for leg in legs:
        hip, knee, ankle, toe = (P[:, leg[k]] for k in ("hip", "knee", "ankle", "toe"))
        foot = toe - ankle
        fwd += foot / np.maximum(np.linalg.norm(foot, axis=1, keepdims=True), 1e-12)
        line = _unit(ankle - hip)
        bend = (knee - hip) - np.sum((knee - hip) * line, axis=1, keepdims=True) * line
        fwd += bend / np.maximum(np.linalg.norm(knee - hip, axis=1, keepdims=True), 1e-12)
    fwd -= np.sum(fwd * up, axis=1, keepdims=True) * up
    return up, fwd


def _geometric_side(positions: FloatArray, up: FloatArray, fwd: FloatArray, a: int, b: int) -> float:
    """How consistently joint ``a`` lies left of ``b``, from -1 (always right) to 1 (always left).

    The cosine between ``a - b`` and left (up x forward), averaged over frames weighted by the
    strength of the forward cues; 0 where they say nothing.
    """
    left = np.cross(up, fwd)
    d = positions[:, a] - positions[:, b]
    weight = float(np.sum(np.linalg.norm(d, axis=1) * np.linalg.norm(left, axis=1)))
    return float(np.sum(d * left)) / weight if weight > 1e-12 else 0.0


def body_joints(
    names: tuple[str, ...], parents: tuple[int, ...], positions: FloatArray, where: str = "skeleton"
) -> dict[str, int]:
    """Indices of the body's joints in a capture skeleton, found by structure (see the module's doc).

    Parameters
    ----------
    names : tuple of str
        Joint names as in the file.
    parents : tuple of int
        Parent of each joint, -1 for the root.
    positions : (F, J, 3) float array
        Joint positions in any unit and axes.
    where : str
        The skeleton's name, for messages.

    Returns
    -------
    dict
        ``neck, head, head_top`` and ``{l,r}_{shoulder,elbow,wrist,hand_tip,hip,knee,ankle,toe}``.

    Raises
    ------
    ValueError
        Saying what could not be found and naming every joint of the skeleton.
    """
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 3 or P.shape[1] != len(parents) or P.shape[2] != 3 or len(names) != len(parents):
        raise ValueError(
            f"{where}: expected positions (F, {len(parents)}, 3) for {len(names)} names and "
            f"{len(parents)} parents, got {P.shape}"
        )
    tree = _tree(names, parents, P)
    try:
        arms, legs = _limbs(tree, where)
        arm = (_arm(tree, arms.a, where), _arm(tree, arms.b, where))
        leg = (_leg(tree, legs.a, where), _leg(tree, legs.b, where))
        head = _head(tree, arms, legs, where)
        sides = [_name_side(tree, arms), _name_side(tree, legs)]
        if 0 in sides:
            up, fwd = _facing(P, arm, leg)
            geo = [
                _geometric_side(P, up, fwd, arm[0]["shoulder"], arm[1]["shoulder"]),
                _geometric_side(P, up, fwd, leg[0]["hip"], leg[1]["hip"]),
            ]
            for k in range(2):
                if sides[k] == 0:
                    if abs(geo[k]) < _SIDE_CONFIDENCE:
                        raise ValueError(
                            f"{where}: cannot tell left from right: the names do not say and the feet "
                            "and knees do not show which way the body faces"
                        )
                    sides[k] = 1 if geo[k] > 0 else -1
    except ValueError as err:
        raise ValueError(f"{err} (joints: {', '.join(names)})") from None
    out = dict(head)
    for pair_parts, side in ((arm, sides[0]), (leg, sides[1])):
        left, right = pair_parts if side > 0 else pair_parts[::-1]
        out.update({f"l_{k}": v for k, v in left.items()})
        out.update({f"r_{k}": v for k, v in right.items()})
    return out


def head_joint(names: tuple[str, ...], parents: tuple[int, ...], positions: FloatArray) -> int | None:
    """The head joint found by structure, or None where the skeleton's limbs cannot be found."""
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 3 or P.shape[1] != len(parents):
        return None
    tree = _tree(names, parents, P)
    try:
        arms, legs = _limbs(tree, "skeleton")
        return _head(tree, arms, legs, "skeleton")["head"]
    except ValueError:
        return None


__all__ = ["JOINT_ALIASES", "SIDE_WORDS", "body_joints", "clean_name", "head_joint"]
