"""``pemj train-cae``: pretrain (or retrain) the CAE of a world."""

from __future__ import annotations

import argparse
from pathlib import Path

from pemj.cli.arguments import _shortcut_sets
from pemj.cli.progress import _preparation
from pemj.cli.registry import _command
from pemj.common.errors import PemjError


@_command("train-cae")
def _cmd_train_cae(args: argparse.Namespace) -> int:
    """Pretrain (or find) the CAE of the configured dataset; write its loss curve, decodings and history."""
    import json
    import platform

    import torch

    from pemj.common.config import build_config
    from pemj.common.files import atomic_write_text, check_can_create
    from pemj.experiment.runlog import command_line
    from pemj.learning.cae import (
        FrozenEncoder,
        cae_cache_path,
        load_cae,
        resolve_device,
        train_and_save,
        training_threads,
    )
    from pemj.presentation.cae_plots import plot_loss_curve, plot_reconstructions
    from pemj.world.sources import dataset_of

    sets = list(args.sets) + _shortcut_sets(args)
    if args.epochs is not None:
        sets.append(f"cae.epochs={args.epochs}")
    config = build_config(args.config, sets)
    device = resolve_device(config.cae.device)
    out = Path(args.out)
    check_can_create(out, "--out")
    if args.weights:
        check_can_create(args.weights, "--weights", "file")
    dataset = dataset_of(config, _preparation("dataset"))
    path = Path(args.weights) if args.weights else cae_cache_path(config, dataset)
    if path.exists() and not path.is_file():
        raise PemjError(f"--weights {path} is a folder; pass a file")
    if path.is_file() and not args.force:
        from pemj.learning.cae import dataset_fingerprint

        model, metadata = load_cae(path, {"architecture": config.cae.architecture, "code_size": config.cae.code_size})
        if args.weights:  # the cache's file names already say what this command would train
            wanted = {"epochs": config.cae.epochs, "seed": config.cae.seed,
                      "dataset_fingerprint": dataset_fingerprint(dataset)}
            other = [f"{key} {metadata[key]!r}, not {value!r}" for key, value in wanted.items()
                     if metadata.get(key) is not None and metadata[key] != value]
            if other:
                raise PemjError(f"{path} exists and was trained with other settings ({'; '.join(other)}); add "
                                "--force to retrain it, or pass another --weights")
        print(f"pemj: {path} exists; kept it (--force retrains)")
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        model, _, metadata = train_and_save(config, dataset, path, _preparation("cae"))
    epochs = list(range(1, len(metadata.get("train_loss", [])) + 1))
    history = {"epoch": epochs, "train_loss": metadata.get("train_loss", []), "val_loss": metadata.get("val_loss", [])}
    test = dataset.test_indices[:10]
    encoder = FrozenEncoder(model, "float32", metadata, device)
    out.mkdir(parents=True, exist_ok=True)
    plot_loss_curve(history, out / "loss_curve.png", f"CAE pretraining ({config.cae.architecture}, {config.sim.scene})")
    plot_reconstructions(dataset.frames[test], encoder.decode(encoder.encode(dataset.frames[test])),
                         out / "reconstructions.png")
    record = {"command": command_line(), "weights": str(path), "architecture": config.cae.architecture,
              "epochs": config.cae.epochs, "scene": config.sim.scene, "scene_hash": metadata.get("scene_hash"),
              "dataset_fingerprint": metadata.get("dataset_fingerprint"),
              "train_seconds": float(sum(metadata.get("seconds", []) or [0.0])),
              "final_train_loss": (metadata.get("train_loss") or [None])[-1],
              "final_test_loss": (metadata.get("val_loss") or [None])[-1],
              "machine": f"{platform.machine()}, torch {torch.__version__}, {training_threads(config.cae)} threads",
              "device": metadata.get("train_device"),
              "history": history}
    atomic_write_text(out / "history.json", json.dumps(record, indent=2) + "\n")
    print(f"pemj: CAE {path}: final test loss {record['final_test_loss']}, {record['train_seconds']:.0f} s of "
          f"training on {record['device'] or 'an unrecorded device'}; wrote {out}/loss_curve.png, "
          f"reconstructions.png, history.json")
    return 0
