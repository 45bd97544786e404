#!/usr/bin/env python
"""Recipe for the shipped DeepSGM weights (sgm_odometry/matching/weights/deepsgm.pt) and their model card.

    python tools/train_matcher.py train --out /tmp/deepsgm_run          # trains (<= 60 min, 2 threads), exports, writes the card
    python tools/train_matcher.py card --out /tmp/deepsgm_run           # (re)writes the card from a finished run
    python tools/train_matcher.py export --out /tmp/deepsgm_run         # copies the run's best weights + card into the package

``train`` runs ``sgm-odometry train --simulate --seed 0 --max-minutes 60`` (all other settings: the
``training`` section of configs/default.yaml) and keeps the whole run in OUT (checkpoint, history, curves);
``export`` copies OUT/deepsgm.pt and a model card into sgm_odometry/matching/weights/.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WEIGHTS_DIR = REPO / "sgm_odometry" / "matching" / "weights"


def _fmt(v: object, nd: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def card_text(run: Path, command: str) -> str:
    sys.path.insert(0, str(REPO))
    from sgm_odometry.matching.matcher import read_weights

    meta, state = read_weights(run / "deepsgm.pt")
    hist = json.loads((run / "history.json").read_text())
    ex = meta.get("extra", {})
    v = ex.get("validation", {})
    data = ex.get("data", {})
    tr = ex.get("training", {})
    n_params = sum(int(t.numel()) for t in state.values() if t.is_floating_point())
    size_kb = (run / "deepsgm.pt").stat().st_size / 1024
    last = hist[-1] if hist else {}
    rows = []
    for r in hist:
        rows.append(f"| {r['epoch']} | {_fmt(r['train_loss'], 3)} | {_fmt(r['val_loss'], 3)} | {_fmt(r.get('val_ip_pct'))} | "
                    f"{_fmt(r.get('val_ir_pct'))} | {_fmt(r.get('val_registered_pct'))} | {_fmt(r.get('val_far_ip_pct'))} | "
                    f"{_fmt(r.get('val_far_ir_pct'))} | {_fmt(r.get('val_far_registered_pct'))} | {_fmt(r.get('cum_train_s', 0) / 60)} |")
    aug = tr.get("augment", {})
    arch = meta.get("architecture", {})
    geo = (f", distance-aware self-attention ({arch.get('distance_embedding_dim')} RBFs over 0-{arch.get('distance_embedding_max_m')} m)"
           if arch.get("self_attention_geometry") == "distance" else "")
    epoch_s = [r.get("train_s", 0) + r.get("val_s", 0) for r in hist]
    epoch_range = f"{min(epoch_s):.0f}-{max(epoch_s):.0f} s" if epoch_s else "n/a"
    return f"""# DeepSGM matcher weights (`deepsgm.pt`)

Shipped weights of the DeepSGM instance matcher (paper §III-B..E), loaded explicitly by
`DeepSGMMatcher(config, weights_path=...)` / `make_matcher(config)`. {size_kb:.0f} KB, {n_params} parameters,
architecture `{meta.get('ablation')}`{geo} (hash `{meta.get('architecture_hash')}`, the default `matching` config),
classes {', '.join(meta.get('class_names', []))}; torch {meta.get('torch_version')}.

## Data

Simulated only (the project's procedural world + HDL-64E simulator; no real KITTI scan was used for training):
sequences along the KITTI ground-truth trajectories {', '.join(data.get('train_sequences', []))} for training
({data.get('train_frames')} cached frames) and {', '.join(data.get('val_sequences', []))} for validation
({data.get('val_frames')} frames); 08-10 are left untouched for testing. Every {tr.get('frame_stride')}-th frame
plus the next frame of every {tr.get('consecutive_every')}-th one; world seed of sequence XX = seed x 1000 + XX.
Instances from `extract_instances` with the default `semantics` config (ground-truth simulated labels),
GT correspondences from `gt_correspondences` (beta = 1 m), the rest go to the dustbin.
Pairs: {tr.get('pairs_per_epoch')} fresh pairs per epoch, GT distance bins {tr.get('pair_bin_edges_m')} m with weights
{tr.get('pair_bin_weights')} (revisits included), at least {tr.get('min_gt_matches')} GT matches.
Augmentation per side: yaw uniform in +-{aug.get('max_yaw_deg')} deg, horizontal jitter {aug.get('translation_jitter_m')} m,
z jitter {aug.get('z_jitter_m')} m, instance dropout up to {aug.get('max_dropout')}, centroid noise sigma up to
{aug.get('max_centroid_noise_m')} m.

## Training

Seed {ex.get('seed')}; Adam, lr {tr.get('learning_rate')} x {tr.get('lr_decay_per_epoch')} per epoch, batch
{tr.get('batch_size')} pairs, gradient clip {tr.get('grad_clip_norm')}; {tr.get('threads')} torch threads on CPU.
Trained {len(hist)} epochs in {_fmt(last.get('cum_train_s', 0) / 60)} min wall time (validation included) on a
2-core machine shared with other jobs (so fewer than 2 cores on average; epochs took {epoch_range} with the load);
best epoch by `{ex.get('select_metric')}`: **{ex.get('epoch')}**, reached after {_fmt(ex.get('train_seconds', 0) / 60)} min.
The training is deterministic per seed given the epoch count (pairs of epoch e come from `default_rng([seed, e])`);
where the time budget ends it depends on the machine.

## Validation (epoch {ex.get('epoch')}, {_fmt(v.get('val_pairs'), 0)} fixed pairs of 06-07, each side rotated by a random yaw in +-180 deg)

Hard matches: mutual, P > T = 0.7. IP: predicted matches whose centroids agree within 1 m under GT (pooled over
pairs); IR: GT correspondences found; registered: RANSAC (`register_instances`, default config) on the matches
gives RTE < 2 m and RRE < 5 deg.

| pairs | IP % | IR % | registered % | matches / pair |
|---|---|---|---|---|
| all | {_fmt(v.get('val_ip_pct'))} | {_fmt(v.get('val_ir_pct'))} | {_fmt(v.get('val_registered_pct'))} | {_fmt(v.get('val_matches_per_pair'))} |
| < 10 m apart ({_fmt(v.get('val_near_pairs'), 0)}) | {_fmt(v.get('val_near_ip_pct'))} | {_fmt(v.get('val_near_ir_pct'))} | {_fmt(v.get('val_near_registered_pct'))} | {_fmt(v.get('val_near_matches_per_pair'))} |
| >= 10 m apart ({_fmt(v.get('val_far_pairs'), 0)}) | {_fmt(v.get('val_far_ip_pct'))} | {_fmt(v.get('val_far_ir_pct'))} | {_fmt(v.get('val_far_registered_pct'))} | {_fmt(v.get('val_far_matches_per_pair'))} |

Validation loss {_fmt(v.get('val_loss'), 3)}. These are simulated validation pairs, not the paper's KITTI test
pairs: the pair benchmark (`sgm-odometry bench pairs`) measures the test sequences and real frames.

### Per epoch

| epoch | train loss | val loss | IP % | IR % | reg. % | IP >=10 m | IR >=10 m | reg. >=10 m | cum. min |
|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

## Reproduce

```
{command}
```

Independent of the machine's speed (same epochs, no time budget):
`sgm-odometry train --simulate --out DIR --seed {ex.get('seed')} --epochs {len(hist)} --max-minutes 0`.
(`tools/train_matcher.py train` runs the command above; the instance cache, ~80 KB per frame, goes to
`~/.cache/sgm-odometry/instances`; the curves are in the run folder as `curves.png`.) Machine of this run:
{platform.machine()}, Python {platform.python_version()}.
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["train", "card", "export"])
    ap.add_argument("--out", type=Path, required=True, help="run folder")
    ap.add_argument("--max-minutes", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    args, extra = ap.parse_known_args()
    cmd = ["sgm-odometry", "train", "matcher", "--simulate", "--out", str(args.out), "--seed", str(args.seed),
           "--max-minutes", str(args.max_minutes), "--json", str(args.out / "train.json"), *extra]
    if args.action == "train":
        rc = subprocess.call(cmd)
        if rc:
            return rc
    command = " ".join(cmd)
    if (args.out / "command.txt").is_file():
        command = (args.out / "command.txt").read_text().strip()
    (args.out / "MODEL_CARD.md").write_text(card_text(args.out, command))
    if args.action in ("train", "export"):
        WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "deepsgm.pt", WEIGHTS_DIR / "deepsgm.pt")
        shutil.copyfile(args.out / "MODEL_CARD.md", WEIGHTS_DIR / "MODEL_CARD.md")
        if (args.out / "curves.png").is_file():
            shutil.copyfile(args.out / "curves.png", WEIGHTS_DIR / "curves.png")
    print(f"model card: {args.out / 'MODEL_CARD.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
