"""Headless MuJoCo camera images for the Fetch tasks, on the OpenGL backend ``MUJOCO_GL`` names.

``mujoco.Renderer`` takes its OpenGL backend from ``MUJOCO_GL`` as it was when ``mujoco`` was
first imported -- and gymnasium 0.29 imports gymnasium-robotics (hence mujoco) from its plugin
entry points inside ``import gymnasium``, before any of our code can set the variable. So this
module opens its own context with the backend ``MUJOCO_GL`` names *now* (``egl`` when unset:
works without a display, on a GPU or on Mesa's software llvmpipe; ``osmesa`` needs libosmesa;
``glfw`` needs a display) and renders through MuJoCo's own ``MjrContext`` / ``mjr_render``.
"""

from __future__ import annotations

import atexit
import os
import weakref

import numpy as np

__all__ = ["OffscreenRenderer", "gl_backend", "place_goal_marker", "struct_vector"]

_BACKENDS = ("egl", "osmesa", "glfw")


def struct_vector(view: np.ndarray) -> np.ndarray:
    """A writable view of a fixed-size array inside a MuJoCo struct (``MjvCamera.lookat``...).

    mujoco 2.3.x's bindings under numpy 2 return these with stride 0 (all three entries read
    the first and ``cam.lookat[:] = (1, 2, 3)`` writes ``3`` into it; measured with mujoco 2.3.7
    and numpy 2.4), so such a view is rebuilt on the same memory; a good view is returned as is.
    """
    if view.ndim != 1 or view.size < 2 or view.strides[0] != 0:
        return view
    address = view.__array_interface__["data"][0]
    ctype = np.ctypeslib.as_ctypes_type(view.dtype) * view.size
    return np.ctypeslib.as_array(ctype.from_address(address))


def place_goal_marker(robot_env: object) -> None:
    """Put gymnasium-robotics' goal marker (site ``target0``) on the env's goal [m].

    What gymnasium-robotics' ``_render_callback`` does, without its ``mj_forward``: a forward
    call between steps changes the next steps (by up to 0.3 mm over 15 steps; measured), and
    rendering must leave the physics as it is without cameras. The marker is a site: no
    collision, so moving it changes nothing but the images.
    """
    import mujoco

    goal = getattr(robot_env, "goal", None)
    model, data = robot_env.model, robot_env.data
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "target0")
    if goal is None or site < 0:
        return
    body = data.site_xpos[site] - model.site_pos[site]
    model.site_pos[site] = np.asarray(goal, dtype=np.float64)[:3] - body
    data.site_xpos[site] = np.asarray(goal, dtype=np.float64)[:3]


def gl_backend() -> str:
    """The OpenGL backend the Fetch cameras use: ``MUJOCO_GL``, default ``egl``.

    Raises:
        ValueError: ``MUJOCO_GL`` names another backend (the message lists the valid ones).
    """
    name = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    if name not in _BACKENDS:
        raise ValueError(
            f"MUJOCO_GL={name!r} cannot render offscreen camera images: set MUJOCO_GL to one "
            f"of {_BACKENDS} (egl works without a display)"
        )
    return name


def _context_class():
    backend = gl_backend()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    return GLContext


def _load_triton_before_gl() -> None:
    """Load triton's native library before the first GL context.

    Without a GPU, EGL runs on Mesa's llvmpipe, which loads the system LLVM; triton (torch's
    kernel compiler, imported by ``torch.optim`` and ``torch.compile``) bundles another LLVM.
    Loaded in that order the process segfaults in triton's import (measured here: a Fetch
    camera observation, then ``torch.optim.AdamW``); in the other order both work.
    """
    try:
        import triton._C.libtriton  # noqa: F401
    except Exception:  # noqa: BLE001 - no triton (or no working one): nothing to protect
        pass


def _free(mjr, context) -> None:
    # Runs from close(), on garbage collection, or at interpreter exit while the modules still
    # exist (left to GLContext.__del__ during teardown, mujoco.egl prints a traceback).
    mjr.free()
    context.free()


class OffscreenRenderer:
    """Square RGB images of one MuJoCo model from free cameras (``mujoco.MjvCamera``).

    Args:
        model: the ``mujoco.MjModel`` (its ``vis.global_.offwidth/offheight`` must be at least
            ``size``).
        size: image side [px].
    """

    def __init__(self, model, size: int) -> None:
        import mujoco

        _load_triton_before_gl()
        self.size = int(size)
        self._mujoco = mujoco
        self._context = _context_class()(self.size, self.size)
        self._context.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._option = mujoco.MjvOption()
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._rect = mujoco.MjrRect(0, 0, self.size, self.size)
        self._model = model
        self._finalizer = weakref.finalize(self, _free, self._mjr, self._context)
        # mujoco.egl terminates the EGL display in an atexit hook registered when it was
        # imported; atexit runs hooks last-in first-out, so this one (registered later) frees
        # the context while the display still exists. weakref's own exit hook comes too late.
        atexit.register(self._finalizer)

    def render(self, data, camera) -> np.ndarray:
        """``(size, size, 3)`` uint8 image of ``data`` seen from ``camera`` (an MjvCamera)."""
        mj = self._mujoco
        self._context.make_current()
        mj.mjv_updateScene(
            self._model, data, self._option, None, camera, mj.mjtCatBit.mjCAT_ALL, self._scene
        )
        mj.mjr_render(self._rect, self._scene, self._mjr)
        out = np.empty((self.size, self.size, 3), dtype=np.uint8)
        mj.mjr_readPixels(out, None, self._rect, self._mjr)
        return np.ascontiguousarray(out[::-1])  # OpenGL rows run bottom-up

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent)."""
        self._finalizer()  # runs at most once
