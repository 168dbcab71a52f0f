"""`drake-cath bench fluoro`: the simulated C-arm and the closed loop's costs.

- live_frame_512: one 512² live frame of the default plan's deepest shape (the tools'
  Beer-Lambert chords and the quantum noise), against the exact-Poisson draw of the same
  mean image (the baseline: numpy's Poisson on every pixel);
- estimate: segmentation and the model-based lift of that frame, warm from the step before
  (as in the loop);
- contrast_frame: the lumen's path length through the 54k-triangle mesh, once;
- registration of the contrast frame (a = 5 mm, b = -7.5 mm, α = 10°);
- the whole run in a truth world (a = 5 mm, α = 5°), closed loop against open loop, with the
  closed loop's median replan (each replan is a plan from the estimated shape).
"""

import statistics
import time

import numpy as np

from drake_cath.core.configuration import configuration_m_rad
from drake_cath.core.paths import REPO_DIR
from drake_cath.core.timing import median_seconds
from drake_cath.imaging import render
from drake_cath.imaging.carm import CArm, CArmSpec
from drake_cath.imaging.estimator import Estimate, WireEstimator
from drake_cath.imaging.register import LumenRegistration
from drake_cath.loop.closed_loop import RunOptions
from drake_cath.loop.closed_loop import run as run_loop
from drake_cath.loop.truth import TruthSpec, make_truth_world
from drake_cath.planning.run import plan
from drake_cath.planning.scenario import load_scenario, with_overrides
from drake_cath.planning.setup import make_setup

SCENARIO = REPO_DIR / "models" / "scenarios" / "lcca_default.yaml"
RUN_TRUTH = TruthSpec(a_mm=5.0, alpha_deg=5.0)



def run(args) -> dict:
    repeats = max(3, int(getattr(args, "repeats", 5)))
    setup = make_setup(with_overrides(load_scenario(SCENARIO), verify_with="none"))
    outcome = plan(setup)
    carm = CArm.for_anatomy(CArmSpec(), setup.anatomy)
    renderer = render.Renderer(carm)
    rng = np.random.default_rng(0)
    last = outcome.result.path()[-1].result
    tubes = render.tubes_for_tools(setup.tools, last.p_W, last.segments, renderer.attenuation)
    frame = renderer.live_log_attenuation(tubes, rng)
    mean = renderer.mean_counts(renderer.dose.fluoro_nGy_per_frame) * \
        np.exp(-render.tube_attenuation(carm, tubes))
    live = median_seconds(lambda: renderer.live_log_attenuation(tubes, rng), 5 * repeats)
    exact = median_seconds(lambda: rng.poisson(mean), 5 * repeats)
    estimator = WireEstimator(carm, setup.statics, [0, 1])
    v = configuration_m_rad(last.segments, last.rotations_rad, setup.statics.l)
    # Warm, as in the loop: the previous estimate is the shape of the step before.
    before = outcome.result.path()[-2].result
    previous = Estimate(True, segments=list(before.segments),
                        rotations_rad=list(before.rotations_rad), commanded_m_rad=v.copy(),
                        shape=before)
    previous.commanded_m_rad[1::2] = before.rotations_rad
    estimate = median_seconds(lambda: estimator.estimate(frame, v, previous), repeats)
    truth = make_truth_world(setup, TruthSpec(a_mm=5.0, b_mm=-7.5, alpha_deg=10.0))
    mesh = truth.anatomy.mesh_W
    started = time.perf_counter()
    path = render.mesh_path_length(carm, mesh.vertices, mesh.faces)
    contrast_s = time.perf_counter() - started
    registrar = LumenRegistration(carm, setup.anatomy, lambda p: truth.frame.X_AAp(*p))
    dsa = renderer.dsa_log_attenuation(path, rng)
    found = registrar.register(dsa / (renderer.attenuation.contrast_per_cm / render.CM))
    out = {
        "live_frame_512": {"median_ms": round(1e3 * live, 2),
                           "exact_poisson_ms": round(1e3 * exact, 2),
                           "ratio": round(live / exact, 3), "target_ms": 50.0},
        "estimate": {"median_s": round(estimate, 3)},
        "contrast_frame": {"seconds": round(contrast_s, 3),
                           "triangles": int(len(mesh.faces))},
        "registration": {"seconds": round(found.seconds, 2),
                         "evaluations": found.evaluations,
                         "error": [round(float(e), 3) for e in found.params - [5.0, -7.5, 10.0]]},
    }
    truth = make_truth_world(setup, RUN_TRUTH)
    runs = {}
    for closed in (False, True):
        record = run_loop(setup, outcome.plan, truth, RunOptions(closed_loop=closed))
        runs["closed" if closed else "open"] = record
    replans = [r["seconds"] for r in runs["closed"].replans]
    out["run"] = {"truth": RUN_TRUTH.as_dict(),
                  "open_s": round(runs["open"].seconds, 2),
                  "closed_s": round(runs["closed"].seconds, 2),
                  "ratio": round(runs["closed"].seconds / runs["open"].seconds, 2),
                  "open_reached": runs["open"].reached,
                  "closed_reached": runs["closed"].reached,
                  "replans": len(replans),
                  "median_replan_s": round(statistics.median(replans), 3) if replans else None}
    return out
