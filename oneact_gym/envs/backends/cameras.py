"""Real cameras: Intel RealSense (by serial number) and any OpenCV ``VideoCapture`` device.

Both read frames on a background thread and keep only the latest one, stamped with
``time.monotonic()`` when it arrived, so :meth:`read` never blocks the control loop and the env's
staleness watchdog can tell a frozen stream from a live one. A reader that hits an error stores
it in ``last_error`` and stops delivering frames: the watchdog then stops the episode.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from oneact_gym.envs.backends import require
from oneact_gym.envs.backends.protocols import Frame

__all__ = ["OpenCVCamera", "RealSenseCamera", "fit_image", "list_realsense_serials"]


def fit_image(image: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop an (H, W, 3) uint8 image to a square and resize it to ``size`` px, the
    layout of the sim cameras."""
    import cv2

    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    square = image[top : top + side, left : left + side]
    if side == size:
        return np.ascontiguousarray(square)
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(square, (size, size), interpolation=interp)


class _ThreadedCamera:
    """Shared latest-frame reader; subclasses implement ``_open``, ``_grab`` and ``_close``."""

    def __init__(self, name: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self._clock = clock
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self.last_error: str | None = None
        self.frames_read = 0

    def start(self) -> None:
        """Open the device and start the reader thread (idempotent)."""
        if self._thread is not None:
            return
        self._open()
        self._running.set()
        self._thread = threading.Thread(target=self._loop, name=f"camera-{self.name}", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while self._running.is_set():
            try:
                image = self._grab()
            except Exception as exc:  # noqa: BLE001 - reported through last_error and staleness
                self.last_error = f"{type(exc).__name__}: {exc}"
                return
            if image is None:
                continue
            frame = Frame(image, self._clock())
            with self._lock:
                self._frame = frame
                self.frames_read += 1

    def read(self) -> Frame | None:
        """The latest frame, or ``None`` before the first one."""
        with self._lock:
            return self._frame

    def stop(self) -> None:
        """Stop the reader and close the device (idempotent)."""
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()

    def _open(self) -> None:  # pragma: no cover - hardware
        raise NotImplementedError

    def _grab(self) -> np.ndarray | None:  # pragma: no cover - hardware
        raise NotImplementedError

    def _close(self) -> None:  # pragma: no cover - hardware
        pass


def list_realsense_serials() -> list[str]:
    """Serial numbers of the RealSense devices plugged in."""
    rs = require("pyrealsense2", "the RealSense camera backend")
    ctx = rs.context()
    return [d.get_info(rs.camera_info.serial_number) for d in ctx.query_devices()]


class RealSenseCamera(_ThreadedCamera):
    """A RealSense colour stream (D415 in the paper) selected by serial number.

    Args:
        name: key in ``obs["pixels"]``.
        serial: the device's serial number (``rs-enumerate-devices`` or
            :func:`list_realsense_serials`).
        width: stream width [px].
        height: stream height [px].
        fps: stream rate [frames/s].
        timeout_s: how long the reader waits for one frame before it reports an error [s].
    """

    def __init__(
        self,
        name: str,
        serial: str,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        timeout_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(name, clock)
        self.serial = str(serial)
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.timeout_s = float(timeout_s)
        self._pipeline = None

    def _open(self) -> None:  # pragma: no cover - hardware
        rs = require("pyrealsense2", "the RealSense camera backend")
        serials = list_realsense_serials()
        if self.serial not in serials:
            raise RuntimeError(
                f"camera {self.name!r}: no RealSense with serial {self.serial} (found {serials})"
            )
        config = rs.config()
        config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        self._pipeline = rs.pipeline()
        self._pipeline.start(config)

    def _grab(self) -> np.ndarray | None:  # pragma: no cover - hardware
        frames = self._pipeline.wait_for_frames(int(self.timeout_s * 1000))
        color = frames.get_color_frame()
        if not color:
            return None
        return np.asanyarray(color.get_data()).copy()

    def _close(self) -> None:  # pragma: no cover - hardware
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None


class OpenCVCamera(_ThreadedCamera):
    """Any camera OpenCV can open (a webcam index or a stream URL): the fallback.

    Args:
        name: key in ``obs["pixels"]``.
        device: ``VideoCapture`` index (0, 1, ...) or path / URL.
        width: requested width [px] (0 keeps the device default).
        height: requested height [px] (0 keeps the device default).
        fps: requested rate [frames/s] (0 keeps the device default).
    """

    def __init__(
        self,
        name: str,
        device: int | str = 0,
        width: int = 0,
        height: int = 0,
        fps: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(name, clock)
        self.device = device
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self._cap = None

    def _open(self) -> None:
        import cv2

        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            raise RuntimeError(f"camera {self.name!r}: OpenCV cannot open device {self.device!r}")
        for prop, value in (
            (cv2.CAP_PROP_FRAME_WIDTH, self.width),
            (cv2.CAP_PROP_FRAME_HEIGHT, self.height),
            (cv2.CAP_PROP_FPS, self.fps),
        ):
            if value:
                cap.set(prop, value)
        self._cap = cap

    def _grab(self) -> np.ndarray | None:
        import cv2

        ok, bgr = self._cap.read()
        if not ok:
            raise RuntimeError(f"camera {self.name!r}: device {self.device!r} returned no frame")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
