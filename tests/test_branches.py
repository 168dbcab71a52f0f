"""Branch labels (drake_cath.anatomy.branches): the generated arches' and the stEVE tree's
labelled centrelines, the KD-tree lookup against a brute-force nearest-polyline labelling,
and its speed."""

import time
from pathlib import Path

import numpy as np
import pytest

from drake_cath.anatomy.branches import RESAMPLE_MM, BranchMap, branch_map
from drake_cath.anatomy.spec import load_anatomy_spec

MODELS = Path(__file__).resolve().parents[1] / "models" / "anatomy"
STEVE = Path(__file__).resolve().parents[2] / "shared" / "anatomy" / "stEVE_dualdevicenav"
needs_steve = pytest.mark.skipif(not (STEVE / "vessel_architecture_collision.obj").is_file(),
                                 reason="../shared/anatomy/stEVE_dualdevicenav is absent")
ARCHES = ["arch_type1", "arch_type2", "arch_type3", "arch_bovine"]


def label_of(branches: BranchMap, point):
    ids, depth = branches.label(np.asarray(point, float)[None])
    return branches.lines[int(ids[0])].name, float(depth[0])


def brute_force(branches: BranchMap, points: np.ndarray):
    """(branch index, depth, distance, runner-up distance) by projecting every point on every
    segment of every centreline."""
    best = np.full(len(points), np.inf)
    second = np.full(len(points), np.inf)
    label = np.zeros(len(points), int)
    depth = np.zeros(len(points))
    for k, line in enumerate(branches.lines):
        a, b = line.points_mm[:-1], line.points_mm[1:]
        seg = b - a
        length = np.linalg.norm(seg, axis=1)
        s0 = np.concatenate([[0.0], np.cumsum(length)])[:-1]
        t = np.clip(np.einsum("pij,ij->pi", points[:, None] - a[None], seg) / length ** 2, 0, 1)
        d = np.linalg.norm(points[:, None] - (a[None] + t[..., None] * seg[None]), axis=2)
        j = np.argmin(d, axis=1)
        dk = d[np.arange(len(points)), j]
        closer = dk < best
        second = np.where(closer, best, np.minimum(second, dk))
        best = np.where(closer, dk, best)
        label = np.where(closer, k, label)
        depth = np.where(closer, s0[j] + t[np.arange(len(points)), j] * length[j], depth)
    return label, depth, best, second


def lumen_points(branches: BranchMap, n: int, rng) -> np.ndarray:
    """Random points within 0.9 radii of random centreline samples (inside the lumen)."""
    k = rng.integers(0, len(branches.samples_mm), n)
    radius = np.array([line.radius_mm for line in branches.lines])[branches.sample_branch[k]]
    offset = rng.normal(size=(n, 3))
    offset *= (0.9 * radius * rng.random(n) ** (1 / 3) / np.linalg.norm(offset, axis=1))[:, None]
    return branches.samples_mm[k] + offset


@pytest.mark.parametrize("stem", ARCHES)
def test_generated_arch_labels_its_landmarks(stem):
    spec = load_anatomy_spec(MODELS / f"{stem}.yaml")
    branches = branch_map(spec)
    assert {"aorta", "BCA", "LCCA", "LSA", "RCCA", "RSA"} <= set(branches.names)
    assert branches.line("LCCA").parent == ("BCA" if stem == "arch_bovine" else "aorta")
    assert branches.line("RCCA").parent == "BCA" and branches.line("RSA").parent == "BCA"
    for name in ("RCCA", "RSA"):  # their landmark points lie 10 mm in
        point = next(b.point for b in spec.branches if b.name == name)
        assert label_of(branches, point)[0] == name
    name, depth = label_of(branches, spec.target.point)
    assert name == "LCCA" and depth == pytest.approx(20.0, abs=1.0)
    for region in spec.avoid:
        name, depth = label_of(branches, region.center)
        assert name == region.name and depth == pytest.approx(
            20.0 if stem == "arch_bovine" else 10.0, abs=1.0)
    assert label_of(branches, spec.start.point)[0] == "aorta"


@pytest.mark.parametrize("stem", ["arch_type1", "arch_bovine"])
def test_lookup_matches_brute_force_on_random_lumen_points(stem):
    branches = branch_map(load_anatomy_spec(MODELS / f"{stem}.yaml"))
    points = lumen_points(branches, 3000, np.random.default_rng(0))
    ids, depth = branches.label(points)
    label, exact_depth, best, second = brute_force(branches, points)
    clear = second - best > RESAMPLE_MM  # not on the boundary between two branches
    assert clear.mean() > 0.95
    assert np.array_equal(ids[clear], label[clear])
    same = ids == label
    assert np.max(np.abs(depth[same] - exact_depth[same])) < RESAMPLE_MM


def test_lookup_is_fast_enough_for_every_node():
    branches = branch_map(load_anatomy_spec(MODELS / "arch_type1.yaml"))
    points = lumen_points(branches, 200, np.random.default_rng(1))  # two tools' nodes
    branches.label(points)
    start = time.perf_counter()
    for _ in range(200):
        branches.label(points)
    per_call_s = (time.perf_counter() - start) / 200
    assert per_call_s < 1e-3, per_call_s


@needs_steve
def test_steve_tree_labels_from_its_slicer_curves():
    spec = load_anatomy_spec(Path(__file__).parent / "data" / "stEVE_dualdevicenav.yaml")
    branches = branch_map(spec)
    assert {"aorta", "BCA", "LCCA", "LSA", "RCCA", "RSA"} <= set(branches.names)
    assert branches.line("RCCA").parent == "BCA" and branches.line("RSA").parent == "BCA"
    name, depth = label_of(branches, spec.target.point)
    assert name == "LCCA" and 12.0 < depth < 28.0
    assert label_of(branches, [-409.72, 49.77, -38.74])[0] == "LSA"
    assert label_of(branches, spec.start.point)[0] == "aorta"
    points = lumen_points(branches, 2000, np.random.default_rng(2))
    ids, _ = branches.label(points)
    label, _, best, second = brute_force(branches, points)
    clear = second - best > RESAMPLE_MM
    assert np.array_equal(ids[clear], label[clear])
