"""``oneact-gym export DATA OUT --format lerobot|robomimic``: our dataset in another ecosystem's
format (a LeRobotDataset v3.0 folder, or one robomimic HDF5 file); ``oneact-gym export POLICY
OUT.onnx --format onnx``: a saved policy as one ONNX file that onnxruntime runs."""

from __future__ import annotations

import argparse

from oneact_gym._outputs import refuse_overlap
from oneact_gym.cli._args import UserError, check_input_dir

__all__ = ["FORMATS", "add_arguments", "run"]

#: --format value -> what OUT becomes
FORMATS: dict[str, str] = {
    "lerobot": "a LeRobotDataset v3.0 folder (parquet + one mp4 per camera; needs [export])",
    "robomimic": "one robomimic HDF5 file (data/demo_i/{obs,actions,...}, mask/train|valid)",
    "onnx": "DATA is a saved policy: one .onnx file with its normalisation (needs [onnx])",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``oneact-gym export``."""
    parser.add_argument(
        "data",
        metavar="DATA",
        help="dataset folder written by `oneact-gym augment` (--format onnx: a saved policy)",
    )
    parser.add_argument(
        "out", metavar="OUT", help="new folder (lerobot), .hdf5 file (robomimic) or .onnx file"
    )
    parser.add_argument(
        "--format",
        required=True,
        choices=sorted(FORMATS),
        help="; ".join(f"{k}: {v}" for k, v in FORMATS.items()),
    )
    parser.add_argument(
        "--valid-fraction",
        type=float,
        default=0.1,
        help="robomimic: share of demos in mask/valid (every round(1/f)-th demo)",
    )


def _export_onnx(args: argparse.Namespace) -> int:
    from pathlib import Path

    from oneact_gym._outputs import output_lock
    from oneact_gym.policies.action_chunk_policy import ActionChunkPolicy
    from oneact_gym.policies.onnx_policy import export_onnx
    from oneact_gym.policies.serialization import resolve_saved

    refuse_overlap([("OUT", args.out)], [("POLICY", args.data)])
    out = Path(args.out)
    if out.suffix != ".onnx":
        raise UserError(f"OUT {out}: an ONNX file's name ends in .onnx")
    if out.exists():
        raise UserError(
            f"{out}: already exists; export writes a new file: remove it or pick another OUT"
        )
    policy = ActionChunkPolicy.load(resolve_saved(args.data), device="cpu")
    with output_lock(out, folder=False):
        export_onnx(policy, out)
    inputs = "state + scene" if policy.config.use_scene else "state"
    if policy.config.cameras:
        inputs += f" + cameras {list(policy.config.cameras)}"
    print(
        f"wrote {out} (ONNX opset 18, inputs {inputs}, chunks of {policy.config.chunk_size}; "
        f"run it: oneact-gym eval {out})"
    )
    return 0


def run(args: argparse.Namespace) -> int:
    """Export and print one line naming what was written."""
    if args.format == "onnx":
        return _export_onnx(args)
    refuse_overlap([("OUT", args.out)], [("DATA", args.data)])
    check_input_dir(args.data, "DATA", "dataset folder written by `oneact-gym augment`")
    if not 0.0 <= args.valid_fraction < 1.0:
        raise UserError(f"--valid-fraction {args.valid_fraction}: must be in [0, 1)")
    if args.format == "lerobot":
        import json

        from oneact_gym.export.lerobot import export_lerobot

        out = export_lerobot(args.data, args.out)
        info = json.loads((out / "meta" / "info.json").read_text())
        what = (
            f"LeRobotDataset v3.0: {info['total_episodes']} episodes, "
            f"{info['total_frames']} frames at {info['fps']} fps"
        )
    else:
        from oneact_gym.export.robomimic import export_robomimic

        out = export_robomimic(args.data, args.out, valid_fraction=args.valid_fraction)
        what = "robomimic HDF5"
    print(f"wrote {out} ({what})")
    return 0
