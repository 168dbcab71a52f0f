"""2D/3D registration: the anatomy's pose from a contrast (DSA) frame.

The pre-operative lumen is filled with sample points once (along a coarse C-arm's rays, each
standing for its volume: lumen_samples). A candidate pose moves them rigidly, and their
projection, splatted and blurred, is the path-length image (a digitally reconstructed
radiograph) the C-arm would see. The pose maximises its normalised cross-correlation with the
frame's path length (log attenuation / μ of the contrast), coarse to fine (scipy Powell).
The pose is a few parameters (the study's a, b, α) mapped to X_AAp by the caller. With two
C-arms (biplane) the samples, 3D points, serve both views, and the similarity is the mean of
the two views' correlations.
"""

import dataclasses
import time
from typing import Callable, Sequence

import numpy as np
from pydrake.math import RigidTransform
from scipy import ndimage, optimize
from skimage.transform import downscale_local_mean

from drake_cath.core.errors import DrakeCathError
from drake_cath.imaging.carm import CArm
from drake_cath.imaging.render import lumen_samples

# A registration is accepted at this normalised cross-correlation or above: at the true pose
# the DRR and the frame differ only by noise and the splatting (measured 0.97-0.99).
MIN_SIMILARITY = 0.9
BLUR_PX = 1.0
# The lumen is sampled over a field this many times the detector's (a ±30 mm move at the
# isocentre of the default 143 mm field stays inside it).
SAMPLED_FIELD = 1.6


@dataclasses.dataclass
class Registration:
    params: np.ndarray
    X_AAp: RigidTransform
    similarity: float
    evaluations: int
    seconds: float


class LumenRegistration:
    """Registers the nominal anatomy's lumen to contrast frames of one C-arm."""

    def __init__(self, carm, anatomy, pose_of: Callable[[Sequence[float]], RigidTransform],
                 levels: Sequence[int] = (8, 4), sample_step_m: float = 1e-3):
        """`carm`: one C-arm, or a list of them (biplane)."""
        self.carms = [carm] if isinstance(carm, CArm) else list(carm)
        self.carm = self.carms[0]
        self.pose_of = pose_of
        self.levels = list(levels)
        # The samples cover more than the detector sees: a moved anatomy brings vessels from
        # outside the nominal field of view into it.
        sampler = self._level_carm(self.carm, min(self.levels), SAMPLED_FIELD)
        X_WA = anatomy.X_WA
        mesh = anatomy.mesh_A
        vertices_W = X_WA.multiply(mesh.vertices.T).T
        points_W, self.weights = lumen_samples(sampler, vertices_W, mesh.faces, sample_step_m)
        self.points_A = X_WA.inverse().multiply(points_W.T).T
        self.X_WA = X_WA
        self._carms = {(v, f): self._level_carm(c, f) for v, c in enumerate(self.carms)
                       for f in self.levels}

    @staticmethod
    def _level_carm(base: CArm, factor: int, field: float = 1.0) -> CArm:
        """The C-arm binned by `factor`, its detector `field` times as wide (same pitch)."""
        cols = int(round(base.cols * field / factor))
        rows = int(round(base.rows * field / factor))
        spec = dataclasses.replace(base.spec, pixels=[cols, rows], detector_mm=[
            d * field for d in base.spec.detector_mm])
        carm = CArm.__new__(CArm)
        carm.__dict__.update(base.__dict__)
        carm.spec = spec
        carm.cols, carm.rows = cols, rows
        carm.pitch = base.pitch * factor
        return carm

    def drr(self, params, factor: int, view: int = 0) -> np.ndarray:
        """The path length (m) the C-arm at that binning would see for the pose `params`."""
        carm = self._carms[(view, factor)]
        X_WAp = self.X_WA @ self.pose_of(params)
        uv, depth = carm.project(X_WAp.multiply(self.points_A.T).T)
        col, row = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok = (col >= 0) & (col < carm.cols) & (row >= 0) & (row < carm.rows)
        area = np.prod(carm.pitch) * (depth[ok] / carm.sid) ** 2
        image = np.bincount(row[ok] * carm.cols + col[ok], weights=self.weights[ok] / area,
                            minlength=carm.rows * carm.cols)
        return ndimage.gaussian_filter(image.reshape(carm.rows, carm.cols), BLUR_PX)

    def observed(self, path_length_m: np.ndarray, factor: int) -> np.ndarray:
        binned = downscale_local_mean(path_length_m, (factor, factor))
        return ndimage.gaussian_filter(binned, BLUR_PX)

    def register(self, path_length_m, start=(0.0, 0.0, 0.0)) -> Registration:
        """The pose whose DRR best matches the frame (a list of one per C-arm: biplane);
        refuses one below MIN_SIMILARITY."""
        started = time.perf_counter()
        frames = [path_length_m] if isinstance(path_length_m, np.ndarray) else \
            list(path_length_m)
        x = np.asarray(start, float)
        evaluations, similarity = 0, -1.0
        for factor in sorted(self.levels, reverse=True):
            targets = [_normalised(self.observed(f, factor)) for f in frames]

            def cost(p, factor=factor, targets=targets):
                return -float(np.mean([np.sum(_normalised(self.drr(p, factor, v)) * t)
                                       for v, t in enumerate(targets)]))

            coarse = factor == max(self.levels) and len(self.levels) > 1
            found = optimize.minimize(cost, x, method="Powell",
                                      options={"xtol": 0.1 if coarse else 0.02, "ftol": 1e-6})
            x, similarity = found.x, -float(found.fun)
            evaluations += int(found.nfev)
        if not similarity >= MIN_SIMILARITY:
            raise DrakeCathError(
                f"registration did not converge: the contrast frame matches the anatomy's "
                f"projection at best to {similarity:.3f} (needs {MIN_SIMILARITY}); check that "
                f"the frame shows this anatomy, inside the field of view, and the C-arm pose.")
        return Registration(x, self.pose_of(x), similarity, evaluations,
                            time.perf_counter() - started)


def _normalised(image: np.ndarray) -> np.ndarray:
    z = image - image.mean()
    return z / max(np.linalg.norm(z), 1e-30)
