"""Prints, as JSON, an md5 per computation on a run's metrics path, each reaching one numeric library.

Run as a script (``python tests/numerics_probe.py``) under a simulated CPU (library variables set in
the environment) by tests/test_numerics.py: pemj is imported first, as every entry point does, so its
pin (pemj.common.numerics) applies unless ``PEMJ_NUMERICS=native``. No GL; a few seconds.
"""

import hashlib
import json

import pemj  # noqa: F401  (first: the pin, before NumPy loads)
from pemj.common import numerics
import numpy as np  # noqa: E402
import scipy.linalg.blas as scipy_blas  # noqa: E402
import torch  # noqa: E402

from pemj.learning.cae import FrozenEncoder, build_cae  # noqa: E402
from pemj.common.config import GoalsConfig, ModelsConfig  # noqa: E402
from pemj.learning.goals import GoalSOM  # noqa: E402
from pemj.motivation.monitor import ols_slope  # noqa: E402
from pemj.learning.training import OnlineLearner, torch_kernels  # noqa: E402


def _md5(array) -> str:
    if isinstance(array, torch.Tensor):
        array = array.detach().numpy()
    return hashlib.md5(np.ascontiguousarray(array).tobytes()).hexdigest()[:12]


def _learner(gradients: str) -> OnlineLearner:
    learner = OnlineLearner(ModelsConfig(gradients=gradients), seed=3)
    for epoch, n in enumerate((300, 57, 300)):
        rng = np.random.default_rng(epoch)
        learner.update(rng.random((n, 2)), rng.random((n, 32)).astype(np.float32))
    return learner


def main() -> None:
    rng = np.random.default_rng(0)
    a = rng.random((16, 320), dtype=np.float32)
    b = rng.random((320, 320), dtype=np.float32)
    x = (rng.standard_normal(4099) * 3).astype(np.float32)
    hashes = {
        "numpy openblas sgemm": _md5(a @ b),
        "scipy openblas sgemm": _md5(scipy_blas.sgemm(1.0, a, b)),
        "numpy simd exp/tanh/sin": _md5(np.concatenate([np.exp(x), np.tanh(x), np.sin(x)])),
        "torch aten sigmoid/sum": _md5(torch.cat([torch.sigmoid(torch.from_numpy(x)),
                                                  torch.from_numpy(a).sum(dim=0)])),
    }
    for gradients, name in (("hand", "compiled epoch (numba + openblas)"), ("autograd", "autograd epoch (mkl + aten)")):
        learner = _learner(gradients)
        hashes[name] = _md5(torch.cat([learner.flat, learner.acc_delta]))
        hashes[name + " predictions"] = _md5(learner.predict_forward(rng.random((40, 2))))
    frames = (rng.random((40, 64, 64)) * 255).astype(np.uint8)
    codes = FrozenEncoder(build_cae("light", 32, seed=0)).encode(frames)
    hashes["encoder (convolutions)"] = _md5(codes)
    som = GoalSOM(GoalsConfig(), 32, seed=0)
    for start in range(0, 40, 8):
        som.update(codes[start:start + 8])
    hashes["goal som"] = _md5(som.goals)
    hashes["monitor slope"] = float(ols_slope(np.cumsum(x[:50]))).hex()
    record = numerics.record(torch_kernels())
    print(json.dumps({"hashes": hashes, "pinned": record["pinned"], "problems": record["problems"]}))


if __name__ == "__main__":
    main()
