"""The two simulated cameras of the paper: one on the end effector, one isometric corner view.

Images come from PyBullet's ``getCameraImage`` in DIRECT mode, with either the CPU "tiny"
renderer or the EGL plugin (``renderer="egl"``; on a machine without a GPU it runs through Mesa's
llvmpipe). Both are headless. See ``docs/envs.md`` for the measured cost of each.

The TinyRenderer's cost is per triangle, not per pixel: pybullet_data's Panda visual meshes
(~100,000 triangles) took ~40-60 ms per image at 32, 64 and 96 px alike on the 2-core dev VM.
``robot_meshes="coarse"`` (the default) draws the arm with its collision meshes (~3,500
triangles) instead: ~7 ms per image, the same physics (visual shapes take no part in it), a
blockier arm in the images. ``"detailed"`` keeps the visual meshes (docs/act.md).
"""

from __future__ import annotations

import importlib.util
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from oneact_gym.envs._quiet import pybullet as p

__all__ = [
    "CAMERA_NAMES",
    "CameraSpec",
    "CAMERAS",
    "GOAL_COLORS",
    "ROBOT_MESHES",
    "Renderer",
    "camera_layout",
    "coarse_panda_urdf_text",
    "color_goal_markers",
    "panda_meshes",
]

CAMERA_NAMES = ("wrist", "iso")

#: how the Panda arm is drawn in camera images: its collision meshes or its visual meshes
ROBOT_MESHES = ("coarse", "detailed")

_PANDA_URDF = "franka_panda/panda.urdf"  # what panda-gym's Panda loads from pybullet_data


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera.

    Attributes:
        name: camera key in ``obs["pixels"]``.
        mounted: True for a camera that moves with the end effector.
        eye: camera position [m]; EE-relative when ``mounted``.
        target: point looked at [m]; EE-relative when ``mounted``.
        up: up vector of the image.
        fov_deg: vertical field of view in degrees.
        near: near clipping plane [m].
        far: far clipping plane [m].
    """

    name: str
    mounted: bool
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_deg: float
    near: float = 0.01
    far: float = 3.0


# The wrist camera sits behind and above the fingers, looking down past them (the hand keeps a
# fixed orientation in these tasks, so an EE-relative offset is a hand-mounted camera). The iso
# camera looks at the workspace centre from the far corner of the table, as in the paper's figure,
# framed on the workspace: the square where objects and goals are sampled (+-0.15 m, +-0.17 m
# with a block's edges) spans ~50 x 40 of 64 px (a 4 cm block ~5 px), and the hand stays in view
# 0.25 m above it (tests/test_camera_layout.py). The first iso view
# (eye 0.55 m out on each axis, 45 deg) showed the whole table: the square spanned ~35 x 20 px and
# a block ~3 px, too small for cpu-pixels to find (docs/results.md, #13).
CAMERAS: dict[str, CameraSpec] = {
    "wrist": CameraSpec(
        name="wrist",
        mounted=True,
        eye=(-0.06, 0.0, 0.10),
        target=(0.06, 0.0, -0.10),
        up=(1.0, 0.0, 0.0),
        fov_deg=75.0,
    ),
    "iso": CameraSpec(
        name="iso",
        mounted=False,
        eye=(0.35, 0.35, 0.40),
        target=(0.0, 0.0, 0.05),
        up=(0.0, 0.0, 1.0),
        fov_deg=50.0,
    ),
}

#: RGB of the goal markers in every image (panda-gym draws each goal in its object's colour, as a
#: translucent "ghost"; the TinyRenderer ignores alpha, so a goal looked exactly like its object)
GOAL_COLORS: dict[str, tuple[float, float, float]] = {
    "target": (0.9, 0.1, 0.1),  # push, pick-and-place: red (the object is green)
    "target1": (0.9, 0.1, 0.1),  # stack: red for the blue object1
    "target2": (0.9, 0.8, 0.1),  # stack: yellow for the green object2
}


def camera_layout(cameras: tuple[str, ...]) -> dict[str, Any]:
    """What the images of ``cameras`` depend on besides the scene: each camera's pose and field
    of view and the goal markers' colours (a dataset identity key: images made with another
    layout are other images)."""
    specs = {name: [list(CAMERAS[name].eye), list(CAMERAS[name].target), CAMERAS[name].fov_deg]
             for name in cameras}  # fmt: skip
    return {"cameras": specs, "goal_colors": {k: list(v) for k, v in GOAL_COLORS.items()}}


def color_goal_markers(sim: Any) -> None:
    """Redraw the goal markers of panda-gym's ``sim`` in :data:`GOAL_COLORS` (visual only; the
    markers keep panda-gym's alpha, which the GUI shows)."""
    for body, rgb in GOAL_COLORS.items():
        if body in sim._bodies_idx:
            client = sim.physics_client
            alpha = client.getVisualShapeData(sim._bodies_idx[body])[0][7][3]
            client.changeVisualShape(sim._bodies_idx[body], -1, rgbaColor=[*rgb, alpha])


class Renderer:
    """Renders :data:`CAMERAS` for one PyBullet client.

    Args:
        client: a ``pybullet_utils.bullet_client.BulletClient``.
        image_size: square image side in pixels.
        backend: ``"tiny"`` (CPU TinyRenderer) or ``"egl"`` (the pybullet EGL plugin).
    """

    def __init__(self, client, image_size: int, backend: str = "tiny") -> None:
        if backend not in ("tiny", "egl"):
            raise ValueError(f"renderer must be 'tiny' or 'egl', got {backend!r}")
        if not isinstance(image_size, int | np.integer) or not 16 <= image_size <= 1024:
            raise ValueError(f"image_size must be an int in [16, 1024] pixels, got {image_size!r}")
        self.client = client
        self.image_size = int(image_size)
        self.backend = backend
        self._plugin = None
        if backend == "egl":
            spec = importlib.util.find_spec("eglRenderer")
            if spec is None or spec.origin is None:
                raise ImportError("pybullet's eglRenderer module is missing: use renderer='tiny'")
            self._plugin = client.loadPlugin(spec.origin, "_eglRendererPlugin")
            if self._plugin < 0:
                raise RuntimeError("pybullet could not load the EGL renderer: use renderer='tiny'")
        self._flag = p.ER_BULLET_HARDWARE_OPENGL if backend == "egl" else p.ER_TINY_RENDERER
        self._proj = {
            name: client.computeProjectionMatrixFOV(spec.fov_deg, 1.0, spec.near, spec.far)
            for name, spec in CAMERAS.items()
        }
        self._fixed_view = {
            name: client.computeViewMatrix(spec.eye, spec.target, spec.up)
            for name, spec in CAMERAS.items()
            if not spec.mounted
        }

    def render(self, name: str, ee_position: np.ndarray) -> np.ndarray:
        """One ``(image_size, image_size, 3)`` uint8 RGB image from camera ``name``."""
        spec = CAMERAS[name]
        if spec.mounted:
            ee = np.asarray(ee_position, dtype=np.float64)
            view = self.client.computeViewMatrix(
                (ee + spec.eye).tolist(), (ee + spec.target).tolist(), spec.up
            )
        else:
            view = self._fixed_view[name]
        _, _, rgba, _, _ = self.client.getCameraImage(
            self.image_size,
            self.image_size,
            viewMatrix=view,
            projectionMatrix=self._proj[name],
            shadow=0,
            renderer=self._flag,
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(self.image_size, self.image_size, 4)
        return np.ascontiguousarray(rgba[..., :3])

    def close(self) -> None:
        """Unload the EGL plugin if one was loaded."""
        if self._plugin is not None and self._plugin >= 0:
            try:
                self.client.unloadPlugin(self._plugin)
            except Exception:  # noqa: BLE001 - the client may already be gone
                pass
            self._plugin = None


def coarse_panda_urdf_text() -> str:
    """pybullet_data's ``franka_panda/panda.urdf`` with every visual mesh replaced by the
    link's collision mesh (inertia, joints and collision shapes unchanged); mesh paths are
    absolute, so the text loads from any folder."""
    import pybullet_data

    root = Path(pybullet_data.getDataPath()) / "franka_panda"
    text = (root / "panda.urdf").read_text()
    meshes = (root / "meshes" / "collision").as_posix() + "/"
    return text.replace("package://meshes/visual/", meshes).replace(
        "package://meshes/collision/", meshes
    )


@contextmanager
def panda_meshes(sim: Any, robot_meshes: str) -> Iterator[None]:
    """Within the block, panda-gym's ``Panda(sim, ...)`` loads the arm drawn with
    ``robot_meshes`` (one of :data:`ROBOT_MESHES`); ``sim`` is a ``panda_gym.pybullet.PyBullet``.
    """
    if robot_meshes not in ROBOT_MESHES:
        raise ValueError(f"robot_meshes must be one of {list(ROBOT_MESHES)}, got {robot_meshes!r}")
    if robot_meshes == "detailed":
        yield
        return
    # PyBullet parses the file inside loadURDF: a private temporary copy, removed after the
    # block, so nothing is left behind (and parallel workers never share a half-written file)
    tmp = tempfile.TemporaryDirectory(prefix="oneact-gym-panda-")
    coarse = str(Path(tmp.name) / "panda_coarse.urdf")
    Path(coarse).write_text(coarse_panda_urdf_text())
    load = sim.loadURDF

    def load_coarse(body_name: str, **kwargs: Any) -> Any:
        if kwargs.get("fileName") == _PANDA_URDF:
            kwargs["fileName"] = coarse
        return load(body_name, **kwargs)

    sim.loadURDF = load_coarse  # this simulator only, for the block
    try:
        yield
    finally:
        del sim.loadURDF
        tmp.cleanup()
