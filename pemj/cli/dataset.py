"""``pemj dataset``: scan a world, or write its frames for the authors' program."""

from __future__ import annotations

import argparse
from pathlib import Path

from pemj.cli.progress import _preparation
from pemj.cli.registry import _command


@_command("dataset")
def _cmd_dataset(args: argparse.Namespace) -> int:
    from pemj.world.gl import ensure_backend

    backend = ensure_backend()
    import numpy as np

    from pemj.common.config import build_config
    from pemj.common.files import check_can_create
    from pemj.world import dataset as ds
    from pemj.world.assets import scene_hash
    from pemj.world.sources import existing_scene

    config = build_config(args.config, args.sets)
    hashed = scene_hash(existing_scene(config.sim.scene))  # once: the cache name, a kept file's check, the manifest
    out = Path(args.out or config.dataset.path or ds.scan_cache_file(config.dataset, hashed)).expanduser()
    check_can_create(out, "--out", "file")
    if args.jpeg_folder:
        check_can_create(args.jpeg_folder, "--jpeg-folder")
    for option, value in (("--contact-sheet", args.contact_sheet), ("--frame", args.frame),
                          ("--authors-pickle", args.authors_pickle)):
        if value:
            check_can_create(value, option, "file")
    if out.exists() and not args.force:
        data = ds.load_dataset(out, expected_scene_hash=hashed)
        print(f"pemj: {out} exists and matches the scene; kept it (--force rescans)")
    else:
        data = ds.scan(config.sim, config.dataset, progress=_preparation("dataset", f"scanning ({backend})"),
                       scene_hash=hashed)
        ds.save_dataset(data, out)
        print(f"pemj: wrote {out} ({len(data):,} frames, test set of {len(data.test_indices)}, "
              f"scan {data.manifest['scan_wall_s']:.1f} s, {out.stat().st_size / 1e6:.1f} MB)")
    if out.name.startswith("dataset-"):  # a scan named as the cache names it: its test-set file beside it
        ds.refresh_test_set(data, out)
    sheet = Path(args.contact_sheet) if args.contact_sheet else out.with_name(out.stem + "-contact.png")
    print(f"pemj: wrote {ds.contact_sheet(data, sheet)} (contact sheet)")
    if args.frame:
        places = data.places_mm()
        centre = int(np.argmin(np.sum((places - places.mean(axis=0)) ** 2, axis=1)))
        x, y = places[centre]
        print(f"pemj: wrote {ds.save_frame_png(data.frames[centre], args.frame)} "
              f"(frame at x={x:g} mm, y={y:g} mm, 8x)")
    if args.jpeg_folder:
        print(f"pemj: wrote {ds.write_jpeg_folder(data, args.jpeg_folder)} ({len(data):,} JPEG files)")
    if args.authors_pickle:
        print(f"pemj: wrote {ds.write_authors_pickle(data, args.authors_pickle)} ({len(data):,} frames in the authors' "
              "format)")
    return 0
