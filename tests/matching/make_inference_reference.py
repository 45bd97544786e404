"""Regenerate ``data/inference_reference.npz``: DeepSGM outputs of the matcher code as it was before the
inference speed work (commit dcda9d0), on seeded synthetic inputs, for ``test_inference_reference.py``.

    python -m tests.matching.make_inference_reference   (from the repository root)

Only rerun it on purpose (new shipped weights, or a deliberate change of the network's results): the test
exists to show that speed changes leave the outputs unchanged.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
OUT = HERE / "data" / "inference_reference.npz"

#: (seed, instances) of the facade pairs (shipped weights, K = 128, instances dropped / added: M != N)
FACADE_CASES = ((11, 200), (12, 60))
#: seed and sizes of the padded batch through DeepSGM.forward (random weights, K = 32)
BATCH_SEED, BATCH_SIZES = 13, (40, 75)


def weights_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def facade_pair(seed: int, n: int):  # noqa: ANN201 (test helper)
    from sgm_odometry.config import config_from_dict
    from sgm_odometry.matching.synthetic import synthetic_pair

    cfg = config_from_dict({})
    rng = np.random.default_rng(seed)
    return synthetic_pair(rng, n, class_names=tuple(cfg.semantics.classes), fps_points=cfg.semantics.fps_points,
                          knn=cfg.semantics.graph_knn)


def batch_inputs():  # noqa: ANN201
    from tests.matching.helpers import batch, pairs

    bx, by, _ = batch(pairs(BATCH_SEED, BATCH_SIZES))
    return bx, by


def random_model(**overrides: object):  # noqa: ANN201
    from tests.matching.helpers import small_model

    model = small_model(0, **overrides)
    # non-trivial batch-norm statistics, so that folding them into the linear layers is exercised
    g = torch.Generator().manual_seed(1)
    for mod in model.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            mod.running_mean.copy_(torch.randn(mod.running_mean.shape, generator=g) * 0.1)
            mod.running_var.copy_(torch.rand(mod.running_var.shape, generator=g) + 0.5)
    return model


def main() -> None:
    from sgm_odometry.config import config_from_dict
    from sgm_odometry.matching.matcher import SHIPPED_WEIGHTS, make_matcher

    torch.set_num_threads(1)
    out: dict[str, np.ndarray] = {"weights_sha256": np.array(weights_sha256(SHIPPED_WEIGHTS))}
    matcher = make_matcher(config_from_dict({}))
    assert matcher is not None
    for seed, n in FACADE_CASES:
        p = facade_pair(seed, n)
        res = matcher.match_detailed(p.x, p.graph_x, p.y, p.graph_y)
        out[f"facade_{seed}_prob"] = res.assignment.astype(np.float32)  # float32 from the network: lossless
        out[f"facade_{seed}_pairs"] = res.matches.pairs
    bx, by = batch_inputs()
    model = random_model().eval()
    with torch.inference_mode():
        out["eval_log_p"] = model(bx, by).numpy()
        out["eval_log_p_logdomain"] = model(bx, by, fast_sinkhorn=False).numpy()
    model.train()
    out["train_log_p"] = model(bx, by).detach().numpy()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(OUT, **out)
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main()
