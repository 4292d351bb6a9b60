"""pemj's CAE as the authors' program loads a pretrained one, and the proof that both encode alike (issue 37).

    tools/authors/.venv/bin/python tools/authors/convert_cae.py --authors-code ../shared/authors-code \
        --work runs/authors

Runs in the harness's virtual environment (TensorFlow, tf-keras), after ``export_cae.py`` (pemj's) wrote
``WORK/pemj_cae.npz``. It

1. builds the CAE's layers in Keras, puts pemj's weights in them (PyTorch's layouts turned into Keras's) and saves
   ``autoencoder.h5``, ``encoder.h5`` and ``decoder.h5`` in ``WORK/pretrained_models/``, where their driver looks
   for a pretrained CAE and ``run_authors.py`` copies it from into each run's ``models/``;
2. loads them back with their own ``Models.load_autoencoder`` (their code: ``load_model`` of ``autoencoder.h5``,
   the encoder rebuilt from its layers up to the one named ``encoded``), encodes every frame of
   ``WORK/romi_data/compressed_dataset.pkl`` as their program prepares a frame (float32, / 255,
   (n, 64, 64, 1)), and compares those codes with pemj's (float32) and with the float64 evaluation of the same
   weights; writes ``WORK/pretrained_models/cae_check.json``.

pemj ships its ``light`` CAE (strided convolutions, transposed convolutions), not their layers (``paper`` in
pemj: three 3×3 convolutions of 256, 128, 128 filters with max pooling, their decoder of up-sampling). Their
loader takes any chain of Keras layers whose encoder ends in a layer named ``encoded``, so the light CAE is
written as such a chain: PyTorch's symmetric padding of a stride-2 convolution is Keras's ``ZeroPadding2D`` of
one row and column before a ``valid`` convolution (Keras's ``same`` pads after instead: another alignment), and
a transposed convolution's padding is ``Cropping2D`` of its full output. ``paper`` weights convert too.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np

FRAME_SIDE = 64
"""Their ``image_size`` (parameters.py) and pemj's frames."""

PIXEL_SCALE = 255.0
"""Their frames are ``astype('float32') / 255`` (cam_sim.py, main.py); pemj's ``frames_to_tensor`` divides alike."""

FLOAT32_EPS = float(np.finfo(np.float32).eps)


def conv_kernel(weight: np.ndarray) -> np.ndarray:
    """PyTorch Conv2d (out, in, kh, kw) → Keras Conv2D (kh, kw, in, out); both cross-correlate, no flip."""
    return np.ascontiguousarray(weight.transpose(2, 3, 1, 0))


def transposed_kernel(weight: np.ndarray) -> np.ndarray:
    """PyTorch ConvTranspose2d (in, out, kh, kw) → Keras Conv2DTranspose (kh, kw, out, in); both are the
    adjoint of the same cross-correlation, no flip."""
    return np.ascontiguousarray(weight.transpose(2, 3, 1, 0))


def dense_from_chw(weight: np.ndarray, channels: int, side: int) -> np.ndarray:
    """A Linear (out, C·H·W) reading a PyTorch flatten (C, H, W) → Keras Dense (H·W·C, out) reading Flatten of
    (H, W, C)."""
    out = weight.shape[0]
    return np.ascontiguousarray(weight.reshape(out, channels, side, side).transpose(2, 3, 1, 0)
                                .reshape(side * side * channels, out))


def dense_to_chw(weight: np.ndarray, bias: np.ndarray, channels: int, side: int) -> tuple[np.ndarray, np.ndarray]:
    """A Linear (C·H·W, in) whose output PyTorch reshapes to (C, H, W) → Keras Dense (in, H·W·C) reshaped to
    (H, W, C), and its bias."""
    inputs = weight.shape[1]
    kernel = weight.reshape(channels, side, side, inputs).transpose(3, 1, 2, 0).reshape(inputs, -1)
    return np.ascontiguousarray(kernel), np.ascontiguousarray(bias.reshape(channels, side, side)
                                                              .transpose(1, 2, 0).reshape(-1))


def light_autoencoder(params: dict[str, np.ndarray], code_size: int):
    """pemj's ``light`` CAE (pemj/learning/cae.py ``_light``) as a Keras chain with its weights."""
    from tf_keras import layers, models

    encoder_convs = [("encoder.0", 8), ("encoder.2", 16), ("encoder.4", 32)]
    decoder_convs = [("decoder.3", 16, "relu"), ("decoder.5", 8, "relu"), ("decoder.7", 1, "sigmoid")]
    image = layers.Input(shape=(FRAME_SIDE, FRAME_SIDE, 1), name="input")
    x = image
    weights = []
    for name, filters in encoder_convs:
        x = layers.ZeroPadding2D(((1, 0), (1, 0)))(x)
        conv = layers.Conv2D(filters, 3, strides=2, padding="valid", activation="relu")
        x = conv(x)
        weights.append((conv, [conv_kernel(params[f"{name}.weight"]), params[f"{name}.bias"]]))
    x = layers.Flatten()(x)
    encoded = layers.Dense(code_size, activation="sigmoid", name="encoded")
    weights.append((encoded, [dense_from_chw(params["encoder.7.weight"], 32, 8), params["encoder.7.bias"]]))
    x = encoded(x)
    grow = layers.Dense(32 * 8 * 8, activation="relu")
    weights.append((grow, list(dense_to_chw(params["decoder.0.weight"], params["decoder.0.bias"], 32, 8))))
    x = layers.Reshape((8, 8, 32))(grow(x))
    for name, filters, activation in decoder_convs:
        up = layers.Conv2DTranspose(filters, 4, strides=2, padding="valid", activation=activation)
        x = layers.Cropping2D(1)(up(x))
        weights.append((up, [transposed_kernel(params[f"{name}.weight"]), params[f"{name}.bias"]]))
    model = models.Model(image, x)
    for layer, values in weights:
        layer.set_weights(values)
    return model


def paper_autoencoder(params: dict[str, np.ndarray], code_size: int):
    """pemj's ``paper`` CAE (their layers, pemj/learning/cae.py ``_paper``) as a Keras chain with its weights."""
    from tf_keras import layers, models

    image = layers.Input(shape=(FRAME_SIDE, FRAME_SIDE, 1), name="input")
    x = image
    weights = []
    for name, filters in (("encoder.0", 256), ("encoder.3", 128), ("encoder.6", 128)):
        conv = layers.Conv2D(filters, 3, padding="same", activation="relu")
        x = layers.MaxPooling2D(2, padding="same")(conv(x))
        weights.append((conv, [conv_kernel(params[f"{name}.weight"]), params[f"{name}.bias"]]))
    x = layers.Flatten()(x)
    encoded = layers.Dense(code_size, activation="sigmoid", name="encoded")
    weights.append((encoded, [dense_from_chw(params["encoder.10.weight"], 128, 8), params["encoder.10.bias"]]))
    x = encoded(x)
    grow = layers.Dense(64, activation="relu")
    weights.append((grow, list(dense_to_chw(params["decoder.0.weight"], params["decoder.0.bias"], 1, 8))))
    x = layers.Reshape((8, 8, 1))(grow(x))
    for name, filters in (("decoder.3", 32), ("decoder.6", 128), ("decoder.9", 512)):
        conv = layers.Conv2D(filters, 3, padding="same", activation="relu")
        x = layers.UpSampling2D(2)(conv(x))
        weights.append((conv, [conv_kernel(params[f"{name}.weight"]), params[f"{name}.bias"]]))
    last = layers.Conv2D(1, 3, padding="same", activation="sigmoid", name="decoded")
    weights.append((last, [conv_kernel(params["decoder.12.weight"]), params["decoder.12.bias"]]))
    model = models.Model(image, last(x))
    for layer, values in weights:
        layer.set_weights(values)
    return model


ARCHITECTURES = {"light": light_autoencoder, "paper": paper_autoencoder}


def split(autoencoder, code_size: int):
    """Encoder and decoder models of the chain, as their ``build_autoencoder`` splits theirs."""
    from tf_keras import layers, models

    index = [layer.name for layer in autoencoder.layers].index("encoded")
    encoder = models.Model(autoencoder.input, autoencoder.layers[index].output)
    code = layers.Input(shape=(code_size,))
    x = code
    for layer in autoencoder.layers[index + 1:]:
        x = layer(x)
    return encoder, models.Model(code, x)


def their_frames(pickle_path: Path, authors_code: Path) -> np.ndarray:
    """The frames of their dataset file, prepared as their program prepares one: float32 / 255, (n, 64, 64, 1)."""
    sys.path.insert(0, str(authors_code / "scripts"))  # their utils.Position, which the pickle names
    with gzip.open(pickle_path, "rb") as handle:
        entries = pickle.load(handle)
    frames = np.stack([np.asarray(entry["image"]) for entry in entries]).astype("float32") / PIXEL_SCALE
    return frames.reshape(len(frames), FRAME_SIDE, FRAME_SIDE, 1)


def load_with_their_code(models_module: types.ModuleType, folder: Path, code_size: int):
    """Their ``Models.load_autoencoder`` on ``folder``'s three files: the encoder their program will use."""
    holder = object.__new__(models_module.Models)
    parameters = {"directory_models": str(folder) + "/", "cae_filename": "autoencoder.h5",
                  "encoder_filename": "encoder.h5", "decoder_filename": "decoder.h5", "image_size": FRAME_SIDE,
                  "image_channels": 1, "code_size": code_size, "verbosity_level": 0}

    class Parameters(dict):
        def get(self, key, default=None):
            return self[key]

    holder.load_autoencoder(Parameters(parameters))
    return holder.encoder


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--authors-code", required=True, type=Path, help="a checkout of their repository")
    parser.add_argument("--work", required=True, type=Path, help="holds pemj_cae.npz and romi_data/")
    args = parser.parse_args()
    work, authors_code = args.work.resolve(), args.authors_code.resolve()
    exported = work / "pemj_cae.npz"
    if not exported.is_file():
        raise SystemExit(f"{exported} is missing; write it first, in pemj's venv: python tools/authors/export_cae.py "
                         f"--work {args.work}")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run_authors import apply_shims

    shims = apply_shims()
    with np.load(exported) as data:
        architecture, code_size = str(data["architecture"]), int(data["code_size"])
        params = {key[len("param/"):]: data[key] for key in data.files if key.startswith("param/")}
        codes32, codes64, dataset_sha256 = data["codes32"], data["codes64"], str(data["dataset_sha256"])
    if architecture not in ARCHITECTURES:
        raise SystemExit(f"{exported}: architecture {architecture!r} is neither of {', '.join(ARCHITECTURES)}")
    autoencoder = ARCHITECTURES[architecture](params, code_size)
    encoder, decoder = split(autoencoder, code_size)
    folder = work / "pretrained_models"
    folder.mkdir(exist_ok=True)
    for model, name in ((autoencoder, "autoencoder.h5"), (encoder, "encoder.h5"), (decoder, "decoder.h5")):
        model.compile(optimizer="adam", loss="mean_squared_error")  # as theirs are saved
        model.save(folder / name)
    sys.path.insert(0, str(authors_code / "scripts"))
    import models as their_models

    theirs = load_with_their_code(their_models, folder, code_size)
    frames = their_frames(work / "romi_data" / "compressed_dataset.pkl", authors_code)
    if len(frames) != len(codes32):
        raise SystemExit(f"the dataset holds {len(frames):,} frames, pemj_cae.npz codes of {len(codes32):,}: "
                         "export again after writing the dataset")
    keras_codes = theirs.predict(frames, batch_size=256, verbose=0).astype(np.float32)
    against_pemj = np.abs(keras_codes.astype(np.float64) - codes32)
    against_f64 = np.abs(keras_codes.astype(np.float64) - codes64)
    pemj_f64 = np.abs(codes32.astype(np.float64) - codes64)
    check = {"architecture": architecture, "code_size": code_size, "frames": int(len(frames)),
             "dataset_sha256": dataset_sha256, "shims": shims,
             "max_abs": {"keras_vs_pemj": float(against_pemj.max()), "keras_vs_float64": float(against_f64.max()),
                         "pemj_vs_float64": float(pemj_f64.max())},
             "mean_abs": {"keras_vs_pemj": float(against_pemj.mean()), "keras_vs_float64": float(against_f64.mean()),
                          "pemj_vs_float64": float(pemj_f64.mean())},
             "float32_eps": FLOAT32_EPS,
             "codes_identical": int((keras_codes == codes32).all(axis=1).sum()),
             "versions": {"tensorflow": __import__("tensorflow").__version__, "numpy": np.__version__},
             "cores": os.cpu_count()}
    (folder / "cae_check.json").write_text(json.dumps(check, indent=2) + "\n")
    print(f"convert_cae: {architecture} CAE saved in {folder}; their loader's codes of {len(frames):,} frames: "
          f"max |Keras - pemj| {check['max_abs']['keras_vs_pemj']:.3g}, max |Keras - float64| "
          f"{check['max_abs']['keras_vs_float64']:.3g}, max |pemj - float64| {check['max_abs']['pemj_vs_float64']:.3g} "
          f"(float32 eps {FLOAT32_EPS:.3g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
