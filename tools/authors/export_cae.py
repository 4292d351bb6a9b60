"""Export pemj's CAE for the authors' program, with pemj's codes of their frames (issue 37). Runs in pemj's venv.

    python tools/authors/export_cae.py --work runs/authors [--config configs/authors.yaml]

Writes ``WORK/pemj_cae.npz``, read by ``convert_cae.py`` in the harness's own virtual environment:

- ``param/<name>``: every tensor of the CAE's ``state_dict``, float32, in PyTorch's layout (the Keras layout is
  ``convert_cae.py``'s business, so this file knows nothing of Keras);
- ``architecture``, ``code_size``, ``cae_file`` (the weights file the config's run takes) and ``dataset_sha256``
  (of ``WORK/romi_data/compressed_dataset.pkl``, whose frames were encoded);
- ``codes32``: (N, code_size) float32, pemj's :class:`pemj.learning.cae.FrozenEncoder` on the N frames of that file in
its
  order, as every pemj run encodes;
- ``codes64``: (N, code_size) float64, the same weights evaluated in float64: the reference that says how large
  float32 rounding is.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

DEFAULT_CONFIG = "configs/authors.yaml"
"""The pemj side of the comparison (the v3 scan in the look-up world, the authors' behaviours on)."""


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", required=True, type=Path, help="holds romi_data/compressed_dataset.pkl")
    parser.add_argument("--config", default=DEFAULT_CONFIG, help=f"the pemj config whose CAE is exported "
                                                                 f"(default {DEFAULT_CONFIG})")
    args = parser.parse_args()
    import torch

    from pemj.api import make_config
    from pemj.learning.cae import FrozenEncoder, ensure_cae, frames_to_tensor
    from pemj.world.dataset import read_authors_pickle
    from pemj.world.sources import dataset_of
    from pemj.common.errors import PemjError

    pickle_path = args.work / "romi_data" / "compressed_dataset.pkl"
    try:
        config = make_config(args.config)
        if not pickle_path.is_file():
            raise PemjError(f"{pickle_path} is missing; write it with: pemj dataset --authors-pickle {pickle_path}")
        encoder: FrozenEncoder = ensure_cae(config, dataset_of(config))
        frames = read_authors_pickle(pickle_path, config.dataset).frames
    except PemjError as error:
        print(f"export_cae: {error}", file=sys.stderr)
        return 2
    codes32 = encoder.encode(frames)
    model64 = encoder.model.double().eval()
    with torch.inference_mode():
        codes64 = np.concatenate([model64.encoder(frames_to_tensor(frames[i:i + 1024]).double()).numpy()
                                  for i in range(0, len(frames), 1024)])
    weights = encoder.model.float().state_dict()
    state = {f"param/{name}": tensor.detach().numpy() for name, tensor in weights.items()}
    out = args.work / "pemj_cae.npz"
    np.savez(out, architecture=encoder.model.architecture, code_size=encoder.model.code_size,
             cae_file=str(encoder.metadata.get("cae_file", "")), dataset_sha256=file_sha256(pickle_path),
             codes32=codes32, codes64=codes64, **state)
    print(f"export_cae: {out}: {encoder.model.architecture} CAE, {len(state)} tensors, codes of {len(frames):,} "
          f"frames; float32 against float64: max |d| = {np.abs(codes32 - codes64).max():.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
