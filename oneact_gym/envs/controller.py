"""The proportional controller that turns an absolute end-effector target into a robot command.

One controller serves demo replay (the augmenter), learned policies (the env's ``step``) and the
hardware env's simulated backend, so recorded labels and executed actions mean the same thing.

panda-gym's Panda takes a normalised command ``u`` in ``[-1, 1]^4``: the EE moves by
``0.05 * u[:3]`` metres and the finger width changes by ``0.2 * u[3]`` metres in one control
step. The published One ACT Play code computes ``u_pos = K_pos (target - ee)`` and
``u_grip = K_grip (target_width - width)``, clipped to ``[-1, 1]``, with ``K_pos = 15`` when
recording (20 at evaluation) and ``K_grip = 3``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_K_POS",
    "EVAL_K_POS",
    "DEFAULT_K_GRIP",
    "MAX_EE_STEP_M",
    "MAX_FINGER_STEP_M",
    "ProportionalController",
]

DEFAULT_K_POS = 15.0
EVAL_K_POS = 20.0
DEFAULT_K_GRIP = 3.0
MAX_EE_STEP_M = 0.05  # panda-gym: metres of EE displacement per unit command per control step
MAX_FINGER_STEP_M = 0.2  # panda-gym: metres of finger-width change per unit command


@dataclass(frozen=True)
class ProportionalController:
    """``u = clip(K (target - current), -1, 1)`` for position (K_pos) and gripper (K_grip).

    Attributes:
        k_pos: position gain [1/m] on the EE error in metres.
        k_grip: gripper gain [1/m] on the width error in metres.
    """

    k_pos: float = DEFAULT_K_POS
    k_grip: float = DEFAULT_K_GRIP

    def __post_init__(self) -> None:
        for name in ("k_pos", "k_grip"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive finite gain, got {value!r}")

    def command(
        self, target: np.ndarray, ee_position: np.ndarray, finger_width: float
    ) -> np.ndarray:
        """Normalised robot command for one control step.

        Args:
            target: absolute target ``[x, y, z, width]`` in metres.
            ee_position: current EE position ``[x, y, z]`` in metres.
            finger_width: current finger width in metres.

        Returns:
            ``(4,)`` float64 command in ``[-1, 1]`` for panda-gym's ``Panda.set_action``.
        """
        target = np.asarray(target, dtype=np.float64)
        u = np.empty(4)
        u[:3] = self.k_pos * (target[:3] - np.asarray(ee_position, dtype=np.float64))
        u[3] = self.k_grip * (target[3] - float(finger_width))
        return np.clip(u, -1.0, 1.0)
