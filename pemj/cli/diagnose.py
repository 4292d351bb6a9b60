"""``pemj diagnose``: the learnability of a world."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pemj.cli.progress import _preparation
from pemj.cli.registry import _command
from pemj.common.errors import PemjError


@_command("diagnose")
def _cmd_diagnose(args: argparse.Namespace) -> int:
    import json

    from pemj.common.config import build_config
    from pemj.common.files import atomic_write_text, check_can_create
    from pemj.experiment.diagnose import World, diagnose, markdown_table
    from pemj.learning.cae import ensure_cae
    from pemj.presentation.diagnose_plots import plot_learnability
    from pemj.world.sources import dataset_of

    if args.updates < 1 or args.memory < 1:
        raise PemjError("--updates and --memory must be positive")
    if args.seed < 0:
        raise PemjError("--seed must not be negative")
    if args.dataset and args.jpeg_folder:
        raise PemjError("give --dataset or --jpeg-folder, not both")
    sets = list(args.sets)
    if args.dataset:
        sets.append(f"dataset.path={json.dumps(args.dataset)}")
    if args.jpeg_folder:
        sets.append(f"dataset.authors_folder={json.dumps(args.jpeg_folder)}")
    config = build_config(args.config, sets)
    stem = "-".join(Path(path).stem for path in args.config) or Path(config.sim.scene).stem
    out = Path(args.out) if args.out else Path("runs") / "diagnose" / stem
    check_can_create(out, "--out")
    dataset = dataset_of(config, _preparation("dataset"))
    encoder = ensure_cae(config, dataset, _preparation("cae"))
    world = World.of(dataset, encoder.encode, config.sim.motor_range_mm)
    result = diagnose(world, config.models, args.seed, args.memory, args.updates, progress=_preparation("offline"))
    if result["offline"]["memory_size"] < args.memory:
        print(f"pemj: diagnose: --memory {args.memory} is more than this scan's reachable training samples allow; "
              f"the offline models used a memory of {result['offline']['memory_size']}", file=sys.stderr)
    title = args.title or (config.dataset.authors_folder or config.dataset.path or config.sim.scene)
    result["source"] = {"scene": config.sim.scene, "scene_hash": dataset.manifest.get("scene_hash"),
                        "dataset": config.dataset.path, "jpeg_folder": config.dataset.authors_folder,
                        "camera": dataset.manifest.get("camera"),
                        "cae": {k: encoder.metadata.get(k) for k in ("dataset_fingerprint", "epochs", "seed")}
                        if getattr(encoder, "metadata", None) else None,
                        "cae_weights": config.cae.weights, "cae_architecture": config.cae.architecture,
                        "cae_epochs": config.cae.epochs, "title": title}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "diagnostics.json", json.dumps(result, indent=1, default=float) + "\n")
    atomic_write_text(out / "diagnostics.md", markdown_table(result, title))
    figure = plot_learnability(result, out / "learnability.png", title)
    c = result["criteria"]
    print(f"pemj: {title}: {'learnable' if result['learnable'] else 'not learnable'} "
          f"(offline F {c['forward_ratio']['value']:.2f} x predict-the-mean, limit {c['forward_ratio']['limit']}; "
          f"affine R2 {c['affine_r2']['value']:.2f}, limit {c['affine_r2']['limit']}); wrote {figure}")
    return 0
