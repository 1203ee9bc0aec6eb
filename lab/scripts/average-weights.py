#!/usr/bin/env python3
"""Interpolate the weights of two checkpoints of one architecture: (1 - alpha) * A + alpha * B.

Weight-space ensembling of a model and its fine-tuned copy (WiSE-FT, Wortsman et al., CVPR 2022): the
interpolated weights often keep the original model's accuracy on its own data and much of the fine-tune's gain
on the shifted one. Here A is the committed model, B a fine-tune on other renders (phase 7, sunlit leaves).
Floating-point tensors are interpolated; integer buffers (BatchNorm's batch counter) are A's. The output is a
stripped checkpoint in A's layout (the weights under ``model``, as Ultralytics' best.pt), which `harvest export`
reads.

    python lab/scripts/average-weights.py A.pt B.pt --alpha 0.5 -o runs/wise/gda-0.5.pt
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger("average-weights")


def _module(ckpt: dict):
    m = ckpt.get("ema") if ckpt.get("ema") is not None else ckpt.get("model")  # a module's truth value is its length
    if m is None:
        raise ValueError("no 'ema' or 'model' in the checkpoint")
    return m


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path, help="checkpoint A (alpha 0)")
    ap.add_argument("b", type=Path, help="checkpoint B (alpha 1)")
    ap.add_argument("--alpha", type=float, default=0.5, help="weight of B, in [0, 1]")
    ap.add_argument("-o", "--out", type=Path, required=True)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not 0.0 <= args.alpha <= 1.0:
        ap.error(f"--alpha must be in [0, 1], got {args.alpha}")
    import torch

    ca = torch.load(args.a, map_location="cpu", weights_only=False)
    cb = torch.load(args.b, map_location="cpu", weights_only=False)
    ma, mb = _module(ca), _module(cb)
    sa, sb = ma.state_dict(), mb.state_dict()
    if sa.keys() != sb.keys() or any(sa[k].shape != sb[k].shape for k in sa):
        raise SystemExit(f"{args.a} and {args.b} are not the same architecture")
    mixed = {
        k: ((1 - args.alpha) * sa[k].float() + args.alpha * sb[k].float()).to(sa[k].dtype)
        if sa[k].is_floating_point()
        else sa[k]
        for k in sa
    }
    ma.load_state_dict(mixed)
    out = {k: v for k, v in ca.items() if k not in ("optimizer", "ema", "updates")}
    out.update(model=ma, ema=None, optimizer=None, epoch=-1, best_fitness=None)
    out["interpolation"] = {"a": str(args.a), "b": str(args.b), "alpha": args.alpha}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, args.out)
    log.info("wrote %s: (1 - %.2f) * %s + %.2f * %s", args.out, args.alpha, args.a, args.alpha, args.b)
    return 0


if __name__ == "__main__":
    sys.exit(main())
