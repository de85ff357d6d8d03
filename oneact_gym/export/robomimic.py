"""Export a dataset as one robomimic HDF5 file (the layout robomimic's and MimicGen's tools read).

Layout of ``OUT.hdf5`` (``T_i`` steps in demo ``i``, ``S`` scene entries, metres)::

    /data                       attrs: total (sum of T_i), env_args (JSON: env_name, type,
                                env_kwargs)
    /data/demo_<i>              attrs: num_samples (T_i)
        obs/state               (T_i, 4)  float32  EE x, y, z + finger width
        obs/scene               (T_i, S)  float32  object/goal positions (3 per body)
        obs/<camera>_image      (T_i, H, W, 3) uint8 (camera datasets; robomimic's image suffix)
        next_obs/...            the same keys one step later (the last step repeated)
        actions                 (T_i, 4)  float32  commanded absolute EE target + width
        rewards                 (T_i,)    float32  1 at the last step (every episode succeeded)
        dones                   (T_i,)    uint8    1 at the last step
        states                  (T_i, 4 + S) float32  [state, scene]: our full simulator state
    /mask/train, /mask/valid    byte strings: the demo names of each split

``env_args["type"]`` is robomimic's ``EnvType.GYM_TYPE`` (2) with the gymnasium id as
``env_name``; ``env_args["env_kwargs"]`` holds the keyword arguments that rebuild the env that
recorded the data (``obs_mode``, ``cameras``, ``image_size``). The validation split is every
``round(1 / valid_fraction)``-th demo, so it is the same for every run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from oneact_gym._io import atomic_write, check_free_space, remove_stale_temps
from oneact_gym._outputs import writes_output
from oneact_gym.export.source import STATE_NAMES, ExportSource, check_new_output, scene_names

__all__ = ["GYM_ENV_TYPE", "export_robomimic"]

#: robomimic's ``EnvType.GYM_TYPE``
GYM_ENV_TYPE = 2


def _env_args(source: ExportSource) -> dict:
    kwargs = {"obs_mode": source.meta.get("obs_mode", "state")}
    if source.cameras:
        kwargs["cameras"] = list(source.cameras)
        kwargs["image_size"] = source.image_size
    return {
        "env_name": source.spec.env_id,
        "type": GYM_ENV_TYPE,
        "env_kwargs": kwargs,
        "oneact_gym": {
            "task": source.spec.name,
            "fps": source.fps,
            "state_names": list(STATE_NAMES),
            "scene_names": list(scene_names(source.spec)),
            "source_dataset": str(source.directory),
        },
    }


def _room(source_bytes: int) -> int:
    """Free bytes to ask for before writing episodes of ``source_bytes`` in the source folder."""
    return int(2.2 * source_bytes) + (64 << 10)


def _valid_indices(n: int, valid_fraction: float) -> set[int]:
    if not 0.0 <= valid_fraction < 1.0:
        raise ValueError(f"valid_fraction must be in [0, 1), got {valid_fraction}")
    if valid_fraction == 0.0 or n < 2:
        return set()
    every = max(2, round(1.0 / valid_fraction))
    return set(range(every - 1, n, every))


@writes_output("out", folder=False)  # one exporter per OUT (the lock lies beside it)
def export_robomimic(
    data: str | os.PathLike, out: str | os.PathLike, *, valid_fraction: float = 0.1
) -> Path:
    """Write the dataset folder ``data`` as the robomimic HDF5 file ``out`` (atomically).

    Args:
        data: a oneact-gym dataset folder (checked first).
        out: the new ``.hdf5`` file (must not exist).
        valid_fraction: share of demos in ``mask/valid`` (every ``round(1/f)``-th demo).

    Returns:
        the written file.
    """
    out = check_new_output(out)
    source = ExportSource.open(data)
    valid = _valid_indices(source.n_episodes, valid_fraction)
    remove_stale_temps(out.parent, (out.name,))  # what a killed export of OUT left
    # HDF5 can crash once one of its writes fails, so it must never meet a full disk: obs and
    # next_obs hold each episode's data twice, compressed as in the source files
    sizes = [p.stat().st_size for p in source.files]
    check_free_space(out, _room(sum(sizes)))

    def write(tmp: str) -> None:
        total = 0
        names: list[str] = []
        with h5py.File(tmp, "w") as f:
            grp = f.create_group("data")
            for i, ep in enumerate(source.episodes()):
                check_free_space(out, _room(sizes[i]))  # another writer may fill the disk
                name = f"demo_{i}"
                names.append(name)
                demo = grp.create_group(name)
                t = len(ep)
                obs = {"state": ep.qpos.astype(np.float32), "scene": ep.scene.astype(np.float32)}
                for cam in source.cameras:
                    obs[f"{cam}_image"] = ep.images[cam]
                for key, value in obs.items():
                    comp = {"compression": "gzip", "compression_opts": 4} if value.ndim == 4 else {}
                    demo.create_dataset(f"obs/{key}", data=value, **comp)
                    nxt = np.concatenate([value[1:], value[-1:]], axis=0)
                    demo.create_dataset(f"next_obs/{key}", data=nxt, **comp)
                demo.create_dataset("actions", data=ep.action.astype(np.float32))
                last = np.zeros(t, dtype=np.float32)
                last[-1] = 1.0
                demo.create_dataset("rewards", data=last)
                demo.create_dataset("dones", data=last.astype(np.uint8))
                demo.create_dataset("states", data=np.concatenate([obs["state"], obs["scene"]], 1))
                demo.attrs["num_samples"] = t
                demo.attrs["seed"] = int(ep.attrs.get("seed", -1))
                total += t
            grp.attrs["total"] = total
            grp.attrs["env_args"] = json.dumps(_env_args(source))
            train = [n for i, n in enumerate(names) if i not in valid]
            val = [n for i, n in enumerate(names) if i in valid]
            f.create_dataset("mask/train", data=np.array(train, dtype="S"))
            f.create_dataset("mask/valid", data=np.array(val, dtype="S"))

    return atomic_write(out, write)
