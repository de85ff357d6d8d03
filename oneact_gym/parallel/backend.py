"""The active job backend: ``local`` (this process and its replay pool) or ``ray``.

``with use_backend("ray", address):`` starts a local Ray instance (``address=None``), joins a
running cluster (``"auto"`` or ``"ray://host:10001"`` / ``"host:6379"``), and makes
:func:`active` return a :class:`RayBackend` for the block; generation
(:func:`oneact_gym.augment.generation.generate_dataset`), evaluation
(:func:`oneact_gym.experiments.stages.evaluate_variants`) and ``bench`` then send their jobs to
Ray. Outside
such a block :func:`active` is ``None`` and everything runs as before. This module imports no
Ray: Ray is the optional ``[ray]`` extra, and :func:`import_ray` says how to install it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["BACKENDS", "RAY_INSTALL_HINT", "RayBackend", "active", "import_ray", "use_backend"]

#: the names ``--backend`` accepts
BACKENDS = ("local", "ray")
RAY_INSTALL_HINT = 'the ray backend needs Ray: pip install "oneact-gym[ray]"'

_active: RayBackend | None = None


@dataclass(frozen=True)
class RayBackend:
    """The Ray instance this process is connected to.

    Attributes:
        address: what was passed to ``ray.init`` (``None``: a local instance started here).
    """

    address: str | None

    def cpus(self) -> int:
        """CPUs of the whole cluster (>= 1), what ``--workers`` defaults to under Ray."""
        ray = import_ray()
        return max(1, int(ray.cluster_resources().get("CPU", 1)))


def import_ray() -> Any:
    """The ``ray`` module, or ``ImportError`` with the one-line install hint."""
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_INSTALL_HINT) from None
    return ray


def active() -> RayBackend | None:
    """The Ray backend of the enclosing :func:`use_backend` block, or ``None`` (local)."""
    return _active


@contextlib.contextmanager
def use_backend(
    backend: str, address: str | None = None, num_cpus: int | None = None
) -> Iterator[RayBackend | None]:
    """Run the block on ``backend``; see the module docstring.

    Args:
        backend: ``"local"`` (the block runs unchanged) or ``"ray"``.
        address: Ray address: ``None`` starts a local instance (loopback only, no dashboard),
            ``"auto"`` joins the cluster this node belongs to, anything else is passed to
            ``ray.init(address=...)``. Already connected (``ray.is_initialized()``): used as is.
        num_cpus: CPUs of a local instance (``None``: all of this machine's).

    Raises:
        ValueError: an unknown backend, or ``address`` / ``num_cpus`` with ``local``.
        ImportError: Ray is not installed (one line with the install hint).
    """
    global _active
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "local":
        if address is not None:
            raise ValueError(f"--ray-address {address!r} needs --backend ray")
        yield None
        return
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        if address is None:
            ray.init(
                num_cpus=num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                **_runtime_env(),
            )
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False,
                     **_runtime_env())  # fmt: skip
        started = True
    previous, _active = _active, RayBackend(address)
    try:
        yield _active
    finally:
        _active = previous
        if started:
            ray.shutdown()


def _runtime_env() -> dict[str, Any]:
    """``ray.init``'s ``runtime_env``: the ``--import`` modules of the CLI (and the current
    folder on the path, as the driver has it), so that tasks can build the user's envs."""
    from oneact_gym.tasks import IMPORT_ENV

    imports = os.environ.get(IMPORT_ENV)
    if not imports:
        return {}
    path = os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH", "")) if p)
    return {"runtime_env": {"env_vars": {IMPORT_ENV: imports, "PYTHONPATH": path}}}
