"""Which way is up: the view axes shared by the figure and the replay's camera.

The bundled arches' frame A is anatomical (x patient left, y posterior, z superior; their YAML
description says so). Then the front view is coronal, seen from the patient's front with the
patient's left on the viewer's right (radiological convention), and the side view is sagittal,
seen from the patient's left. For any other frame, "up" is the frame axis closest to the
direction from the introducer to the target (superior, for femoral access to supra-aortic
targets), pointing toward the target, and the two views look along the remaining axes.
"""

import dataclasses

import numpy as np

AXIS_NAMES = "xyz"
_ANATOMICAL_MEANING = {(0, 1): "patient left", (0, -1): "patient right", (1, 1): "posterior",
                       (1, -1): "anterior", (2, 1): "superior", (2, -1): "inferior"}


@dataclasses.dataclass
class View:
    """A projection onto two frame-A axes: `horizontal` to the right, `vertical` up."""
    title: str
    horizontal: int  # frame-A axis index
    horizontal_sign: float
    vertical: int
    vertical_sign: float
    anatomical: bool = False

    @property
    def depth(self) -> int:
        return 3 - self.horizontal - self.vertical

    def unit(self, index: int, sign: float) -> np.ndarray:
        u = np.zeros(3)
        u[index] = sign
        return u

    @property
    def right_A(self) -> np.ndarray:
        return self.unit(self.horizontal, self.horizontal_sign)

    @property
    def up_A(self) -> np.ndarray:
        return self.unit(self.vertical, self.vertical_sign)

    @property
    def toward_viewer_A(self) -> np.ndarray:
        return np.cross(self.right_A, self.up_A)

    def depth_sign(self) -> float:
        """+1 if larger depth-axis coordinates are farther from the viewer, else -1."""
        return float(-self.toward_viewer_A[self.depth])

    def project(self, p_A_mm) -> np.ndarray:
        p = np.atleast_2d(np.asarray(p_A_mm, float))
        return np.column_stack([self.horizontal_sign * p[:, self.horizontal],
                                self.vertical_sign * p[:, self.vertical]])

    def axis_label(self, index: int, sign: float) -> str:
        name = f"{'−' if sign < 0 else ''}{AXIS_NAMES[index]}"
        if self.anatomical:
            return f"{name}: {_ANATOMICAL_MEANING[(index, int(sign))]} (mm)"
        return f"{name}$_A$ (mm)"


def is_anatomical_frame(anatomy) -> bool:
    text = f"{getattr(anatomy.spec, 'description', '')}".lower()
    return "x = patient left" in text and "z = superior" in text


def choose_views(start_A, target_A, anatomical: bool) -> list[View]:
    """[front view, side view]."""
    if anatomical:
        return [View("coronal", 0, 1.0, 2, 1.0, True), View("sagittal", 1, 1.0, 2, 1.0, True)]
    direction = np.asarray(target_A, float) - np.asarray(start_A, float)
    vertical = int(np.argmax(np.abs(direction)))
    sign = 1.0 if direction[vertical] >= 0 else -1.0
    others = [i for i in range(3) if i != vertical]
    return [View(f"view {i + 1}", h, 1.0, vertical, sign) for i, h in enumerate(others)]


def anatomy_views(anatomy, start_W_m, target_W_m) -> list[View]:
    """The views of an anatomy for a task from start to target (world frame, m)."""
    X_AW = anatomy.X_WAp.inverse()
    return choose_views(X_AW @ np.asarray(start_W_m, float), X_AW @ np.asarray(target_W_m, float),
                        is_anatomical_frame(anatomy))
