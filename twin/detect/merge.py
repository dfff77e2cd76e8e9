"""Step 3, second half: the runs of a frame whose boxes nearly touch, merged into one object.

Two implementations of one rule, kept by measurement: `_merge_boxes_sweep` in plain Python below
48 pieces, `_merge_boxes_numpy` from 48 on (2 pieces: one direct test). They give the same groups
on every input (tests/test_detect_golden.py::test_merge_boxes_matches_all_pairs, and the benchmark
checks every call), so which one runs changes no output, only the cost.
`benchmarks/bench_detect.py --part paths` times both on every merge of the golden record's frames:
the sweep is cheaper below about 48 pieces, numpy far cheaper above (hundreds of pieces come from
noisy camera rows), and neither alone is within 5 % of the switch on both the golden and the fig9
frames, so both stay (figures: docs/notes/2026-12-22-detect-package.md).
"""

from __future__ import annotations

import math

import numpy as np


def _continues(a: list[float], b: list[float], k: int, tol_m: float, gap_m: float, max_gap_m: float) -> bool:
    """One box is a thin piece (across axis k: 0 = x, 2 = y) on the line of the other's edge."""
    if gap_m >= max_gap_m:
        return False
    for thin, other in ((a, b), (b, a)):
        if thin[k + 1] - thin[k] < tol_m:
            line = 0.5 * (thin[k] + thin[k + 1])
            if abs(line - other[k]) < tol_m or abs(line - other[k + 1]) < tol_m:
                return True
    return False


_MERGE_NUMPY_MIN = 48  # from this many pieces (noisy rows) the pairs are tested in numpy (figures above)


def _merge_boxes(
    boxes: list[list[float]], merge_m: float, line_tol_m: float = 0.0, line_gap_m: float = 0.0
) -> list[list[int]]:
    """Groups of box indices whose boxes [x0, x1, y0, y1] are closer than merge_m (transitively).

    Also joined: two pieces of one face line (both thinner than line_tol_m across the same line)
    less than line_gap_m apart along it. A face seen at grazing incidence splits where the gap rule
    cuts between widely spaced rays; its pieces are one object, not several with false silhouettes.
    The groups are the connected components, listed by smallest index, members ascending, whatever
    the order of the unions; both implementations below give exactly these.
    """
    n = len(boxes)
    if n >= _MERGE_NUMPY_MIN:
        return _merge_boxes_numpy(boxes, merge_m, line_tol_m, line_gap_m)
    if n == 2:  # the common case (an object and one more run): one test
        return [[0, 1]] if _joins(boxes[0], boxes[1], merge_m, line_tol_m, line_gap_m) else [[0], [1]]
    return _merge_boxes_sweep(boxes, merge_m, line_tol_m, line_gap_m)


def _merge_boxes_numpy(
    boxes: list[tuple[float, float, float, float]], merge_m: float, line_tol_m: float, line_gap_m: float
) -> list[list[int]]:
    """`_merge_boxes` with the pair tests vectorised: the rules of `_joins` in the same float operations.

    Candidate pairs are those within `reach` along the axis the boxes spread most on (sorted
    starts; a superset of the Python sweep's window), then within `reach` on the other axis too
    (every rule needs both gaps below it); numpy gives each pair's gaps and `_continues` exactly,
    and `gx, gy < merge_m` picks the pairs whose math.hypot (numpy's may differ in the last bit) is
    then taken in Python. The components come from hooking roots to the smaller label and pointer
    jumping, so each label ends as its component's smallest index.
    """
    n = len(boxes)
    b = np.array(boxes, dtype=np.float64).reshape(n, 4)
    reach = max(merge_m, line_gap_m, 2.0 * line_tol_m) + 1e-6
    ax = 0 if np.ptp(b[:, 0]) >= np.ptp(b[:, 2]) else 2  # sweep along x (0) or y (2)
    order = np.argsort(b[:, ax], kind="stable")
    start_sorted = b[order, ax]
    window_end = np.searchsorted(start_sorted, b[order, ax + 1] + 2.0 * reach, side="right")
    counts = np.maximum(window_end - np.arange(1, n + 1), 0)
    n_pairs = int(counts.sum())
    if n_pairs == 0:
        return [[i] for i in range(n)]
    first = np.repeat(np.arange(n), counts)
    offsets = np.repeat(np.cumsum(counts) - counts, counts)
    second = first + 1 + (np.arange(n_pairs) - offsets)
    ia, ib = order[first], order[second]
    a, c = b[ia], b[ib]
    gx = np.maximum(np.maximum(a[:, 0] - c[:, 1], c[:, 0] - a[:, 1]), 0.0)
    gy = np.maximum(np.maximum(a[:, 2] - c[:, 3], c[:, 2] - a[:, 3]), 0.0)
    close = ((gy if ax == 0 else gx) < reach).nonzero()[0]
    ia, ib, a, c, gx, gy = ia[close], ib[close], a[close], c[close], gx[close], gy[close]
    n_pairs = close.shape[0]
    joined = np.zeros(n_pairs, dtype=bool)
    if line_gap_m > 0.0:
        for k, gap in ((0, gy), (2, gx)):  # `_continues` across axis k, gap along the other axis
            hit = np.zeros(n_pairs, dtype=bool)
            for thin, other in ((a, c), (c, a)):
                line = 0.5 * (thin[:, k] + thin[:, k + 1])
                on = (np.abs(line - other[:, k]) < line_tol_m) | (np.abs(line - other[:, k + 1]) < line_tol_m)
                hit |= ((thin[:, k + 1] - thin[:, k]) < line_tol_m) & on
            joined |= hit & (gap < line_gap_m)
    # hypot(gx, gy) >= max(gx, gy): only pairs below merge_m on both axes can be that close.
    for p in np.flatnonzero(~joined & (gx < merge_m) & (gy < merge_m)).tolist():
        if math.hypot(float(gx[p]), float(gy[p])) < merge_m:
            joined[p] = True
    ei, ej = ia[joined], ib[joined]
    label = np.arange(n)
    while ei.shape[0]:
        li, lj = label[ei], label[ej]
        if np.array_equal(li, lj):
            break
        low = np.minimum(li, lj)
        np.minimum.at(label, li, low)  # hook each root to the smaller label it meets
        np.minimum.at(label, lj, low)
        while True:  # pointer jumping: every index to its root
            up = label[label]
            if np.array_equal(up, label):
                break
            label = up
    by_label = np.argsort(label, kind="stable")  # groups by smallest index, members ascending
    cuts = (np.flatnonzero(np.diff(label[by_label])) + 1).tolist()
    members = by_label.tolist()
    return [members[s:e] for s, e in zip([0, *cuts], [*cuts, n], strict=True)]


def _joins(a, b, merge_m: float, line_tol_m: float, line_gap_m: float) -> bool:
    """`_merge_boxes`' rule for one pair of boxes [x0, x1, y0, y1]."""
    gx = max(a[0] - b[1], b[0] - a[1], 0.0)
    gy = max(a[2] - b[3], b[2] - a[3], 0.0)
    if math.hypot(gx, gy) < merge_m:
        return True
    return line_gap_m > 0.0 and (
        _continues(a, b, 0, line_tol_m, gy, line_gap_m) or _continues(a, b, 2, line_tol_m, gx, line_gap_m)
    )


def _merge_boxes_sweep(
    boxes: list[list[float]], merge_m: float, line_tol_m: float, line_gap_m: float
) -> list[list[int]]:
    """`_merge_boxes` in plain Python: a sweep over the boxes in order of x0, `_joins` per pair.

    Once a box starts `reach` beyond box i's x1, so do all later ones, and neither rule can join
    them (each needs the x gap below merge_m, line_gap_m or about line_tol_m).
    """
    n = len(boxes)
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    reach = max(merge_m, line_gap_m, 2.0 * line_tol_m) + 1e-6
    order = sorted(range(n), key=lambda i: boxes[i][0])
    for pos, i0 in enumerate(order):
        x1_i = boxes[i0][1]
        for j0 in order[pos + 1 :]:
            if boxes[j0][0] - x1_i >= reach:
                break  # this box and all later ones start too far right
            i, j = (i0, j0) if i0 < j0 else (j0, i0)
            if _joins(boxes[i], boxes[j], merge_m, line_tol_m, line_gap_m):
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return list(groups.values())
