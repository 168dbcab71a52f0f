"""`drake-cath bench sdf`: the smooth signed distance against the exact mesh queries.

For the default arch and each `--anatomy YAML` given (e.g. one `drake-cath anatomy prepare`
wrote for a patient mesh), in one run: a fresh
build of the field (no cache), µs per point of one vectorised call of the smooth field on
points within 3 mm of the wall, µs per point of Drake's exact QueryObject query on a subset
(and of libigl's, which builds the field), their ratio, the field's largest error against
the exact distance on those points, and its gradient against finite differences of itself.
"""

import resource
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.anatomy.scene import DrakeExactDistance
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.errors import DrakeCathError
from drake_cath.core.paths import REPO_DIR
from drake_cath.core.timing import median_seconds
from drake_cath.core.units import MM

DEFAULT_ANATOMY = REPO_DIR / "models" / "anatomy" / "arch_type1.yaml"


def wall_points(anatomy, n: int, depth_m: float = 3 * MM, seed: int = 0) -> np.ndarray:
    """Random points (world frame) within `depth_m` of the wall, on either side, where the
    fine field is defined (within the tools' reach)."""
    rng = np.random.default_rng(seed)
    mesh = anatomy.mesh_W
    kept = []
    count = 0
    for attempt in range(20):
        p, face = trimesh.sample.sample_surface(mesh, 4 * n, seed=seed + attempt)
        p = p + mesh.face_normals[face] * rng.uniform(-depth_m, depth_m, len(p))[:, None]
        p = p[anatomy.lumen.covers(p)]
        p = p[np.abs(anatomy.exact_signed_distance(p)) <= depth_m]
        kept.append(p)
        count += len(p)
        if count >= n:
            break
    return np.concatenate(kept)[:n]


def gradient_check(lumen, p, step=1e-7) -> float:
    _, grad = lumen.signed_distance(p)
    fd = np.stack([(lumen.signed_distance(p + step * e)[0]
                    - lumen.signed_distance(p - step * e)[0]) / (2 * step) for e in np.eye(3)],
                  axis=1)
    return float(np.max(np.abs(fd - grad)))



def bench_anatomy(yaml_path, repeats=5, points=20000, drake_points=400) -> dict:

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        anatomy = load_anatomy(yaml_path)
    start, cpu_start = time.perf_counter(), time.process_time()
    field = anatomy.build_field(rebuild=True)
    build_s = time.perf_counter() - start
    # CPU seconds: on a shared machine the wall time mostly measures the other jobs.
    build_cpu_s = time.process_time() - cpu_start
    p = wall_points(anatomy, points)
    lumen = anatomy.lumen
    lumen.signed_distance(p)  # touch the coefficients once
    smooth_s = median_seconds(lambda: lumen.signed_distance(p), repeats)
    exact = anatomy.exact_signed_distance(p)
    igl_s = median_seconds(lambda: anatomy.exact_signed_distance(p), max(1, repeats // 2))
    drake = DrakeExactDistance(anatomy)
    q = p[:drake_points]
    drake(q[:10])  # its BVH is built on the first query
    drake_s = median_seconds(lambda: drake(q), max(1, repeats // 2))
    d, _ = lumen.signed_distance(p)
    error = d - exact
    drake_error = np.max(np.abs(drake(q) - exact[:len(q)]))
    smooth_us = smooth_s / len(p) * 1e6
    drake_us = drake_s / len(q) * 1e6
    return {
        "triangles": anatomy.report.triangles,
        "spacing_mm": field.h / MM,
        "active_bricks": field.stats.active_bricks,
        "field_MB": round(field.nbytes() / 1e6, 1),
        "coarse_MB": round(field.coeffs.nbytes / 1e6, 1),
        "fine_ratio": field.fine.ratio,
        "fine_tiles": field.stats.fine_tiles,
        "predicted_max_error_mm": round(field.stats.predicted_max_error_m / MM, 4),
        "peak_rss_MB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3),
        "exact_queries": field.stats.exact_queries,
        "build_s": round(build_s, 2),
        "build_cpu_s": round(build_cpu_s, 2),
        "points": len(p),
        "smooth_us_per_point": round(smooth_us, 3),
        "drake_exact_us_per_point": round(drake_us, 2),
        "igl_exact_us_per_point": round(igl_s / len(p) * 1e6, 2),
        "ratio": round(drake_us / smooth_us, 1),
        "max_abs_error_mm": round(float(np.max(np.abs(error))) / MM, 4),
        "max_overestimate_mm": round(float(np.max(error)) / MM, 4),
        "p999_abs_error_mm": round(float(np.quantile(np.abs(error), 0.999)) / MM, 4),
        "fraction_over_0.05mm": float(np.mean(np.abs(error) > 0.05 * MM)),
        "drake_vs_igl_max_diff_mm": float(drake_error / MM),
        "gradient_fd_max_error": gradient_check(lumen, p[:2000]),
    }


def run(args) -> dict:
    repeats = getattr(args, "repeats", 5)
    results = {}
    for path in [DEFAULT_ANATOMY, *map(Path, getattr(args, "anatomy", None) or [])]:
        try:
            if not load_anatomy_spec(path).mesh_path().is_file():
                results[path.stem] = {"skipped": "mesh not found"}
                continue
        except DrakeCathError as e:  # a missing anatomy only skips its row
            results[path.stem] = {"skipped": str(e)}
            continue
        results[path.stem] = bench_anatomy(path, repeats=repeats)
    return results
