"""replay.html: the recorded animation holds the statics' shapes at every plan step, the page
is self-contained, and headless Chromium draws the anatomy and the tools from a file URL."""

import base64
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.core.tools import load_tool
from drake_cath.core.units import MM
from drake_cath.planning.plan_builder import scripted_plan
from drake_cath.statics.telescoping import TelescopingStatics
from drake_cath.viz.figures import plot_plan
from drake_cath.viz.replay import write_replay

msgpack = pytest.importorskip("msgpack")

ROOT = Path(__file__).resolve().parents[1]
STEP_S = 0.25
# The wire leads the catheter at every step, so it shows whichever frame of the animation
# headless Chromium screenshots (with the wire inside the catheter at step 0 it once did not).
STEPS = [([14, 10], [0.0, 0.0]), ([16, 10], [0.0, 0.0]), ([22, 14], [0.0, 0.0]),
         ([22, 14], [90.0, 0.0]), ([30, 14], [90.0, 0.0]), ([38, 14], [90.0, 0.0])]
GUIDEWIRE = "radifocus_glidewire_035"


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    anatomy = load_anatomy(ROOT / "models/anatomy/arch_type1.yaml")
    tools = [load_tool(GUIDEWIRE), load_tool("glidecath_5f")]
    statics = TelescopingStatics(tools, 1.25 * MM, anatomy.p_WB, anatomy.R_WB, anatomy.lumen)
    plan = scripted_plan(anatomy, statics, STEPS)
    out = tmp_path_factory.mktemp("replay")
    path = write_replay(plan, anatomy, statics, out / "replay.html", step_duration_s=STEP_S)
    return plan, anatomy, path


def meshcat_commands(html: str) -> list[dict]:
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(b), raw=False, strict_map_key=False) for b in blobs]


def track_value(animation: dict, name: str, frame: int):
    track = next(t for t in animation["clip"]["tracks"] if t["name"] == name)
    key = next(k for k in track["keys"] if k["time"] == frame)
    return np.asarray(key["value"])


def test_html_holds_the_recorded_plan(replay):
    plan, anatomy, path = replay
    html = path.read_text()
    assert not re.search(r"<script[^>]+src=", html)  # everything inlined: works offline
    commands = meshcat_commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert any(p.startswith("/drake/anatomy/") for p in objects)  # SceneGraph's vessels
    assert f"/drake/tools/{GUIDEWIRE}/node_080" in objects
    assert "/drake/goal/target" in objects and "/drake/goal/avoid_LSA" in objects
    [animation_command] = [c for c in commands if c["type"] == "set_animation"]
    animations = {a["path"]: a for a in animation_command["animations"]}
    fps = next(iter(animations.values()))["clip"]["fps"]
    for k, step in enumerate(plan.steps):
        frame = int(round((k + 0.5) * STEP_S * fps))  # the ToolVisualizer draws mid-step
        tip_node = animations[f"/drake/tools/{GUIDEWIRE}/node_{step.segments[0]:03d}"]
        np.testing.assert_allclose(track_value(tip_node, ".position", frame) / MM, step.tip_mm,
                                   rtol=0, atol=1e-9)
        # A node beyond the tip is parked on it (hidden without a property animation).
        parked = animations[f"/drake/tools/{GUIDEWIRE}/node_079"]
        np.testing.assert_allclose(track_value(parked, ".position", frame) / MM, step.tip_mm,
                                   rtol=0, atol=1e-9)
    # The wire moved: the tip of the last step is far from the first.
    assert np.linalg.norm(np.subtract(plan.steps[-1].tip_mm, plan.steps[0].tip_mm)) > 20


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def test_replay_renders_in_headless_chromium(replay, tmp_path):
    browser = chromium()
    if browser is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    _, _, path = replay
    screenshot = tmp_path / "replay.png"
    command = [browser, "--headless", "--no-sandbox", "--disable-gpu",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}",
               # Offline: no name resolves and no proxy answers.
               "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
               f"--screenshot={screenshot}", "--window-size=1024,768",
               # A wall-clock wait: with --virtual-time-budget this Chromium (156) sometimes
               # never finished the budget (26 s to > 150 s for the same page).
               "--timeout=20000", path.resolve().as_uri()]
    subprocess.run(command, check=True, capture_output=True, timeout=150)
    from PIL import Image
    rgb = np.asarray(Image.open(screenshot).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    background = (r > 245) & (g > 245) & (b > 245)
    vessel = (r > 150) & (r - g > 40) & (r - b > 40)  # the semi-transparent red anatomy
    # The tools seen through the red vessel wall: the blue guidewire turns purple-blue, the
    # green catheter (and the small green target sphere) stay green-dominant.
    wire = (b > r + 20) & (b > g + 20)
    green = (g > r + 20) & (g >= b)
    assert background.mean() > 0.2  # the white page is there ...
    assert vessel.mean() > 0.10  # ... the anatomy fills a good part of it ...
    assert wire.sum() > 100 and green.sum() > 150  # ... and the tools are drawn inside it.
    assert rgb.reshape(-1, 3).std(axis=0).min() > 20


def test_plan_figure(replay, tmp_path):
    plan, anatomy, _ = replay
    explored = np.array([s.tip_mm for s in plan.steps]) + 1.0
    path = plot_plan(plan, anatomy, explored, tmp_path / "plan.png")
    from PIL import Image
    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert image.shape[1] == 2300  # 11.5 in at 200 dpi
    path_blue = (image[..., 2] > 120) & (image[..., 0] < 60) & (image[..., 1] < 90)
    vessel = (image[..., 0] > 150) & (image[..., 0] - image[..., 2] > 50)
    assert vessel.mean() > 0.15 and path_blue.sum() > 500
