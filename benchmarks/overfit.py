"""Can GenAD fit a handful of keyframes? A diagnosis of the whole chain, not of learning (prints numbers).

    python benchmarks/overfit.py SHARDS                       # the first 8 train keyframes, 300 steps of tiny
    python benchmarks/overfit.py SHARDS --keyframes 16 --steps 600 --set geometry.bev_h=48

Trains on the first ``--keyframes`` keyframes of the train split (one scene, time order) without augmentation,
then predicts exactly those keyframes and scores them with ``genad_eval`` (``--allow-partial`` semantics: the
rest of the split is reported missing). If targets, box coding, decoding, the predictions writer and the
evaluator agree, the fitted keyframes score planning L2 ≈ 0, map AP ≈ 1 and, for every detection class present,
AP close to 1. What stays below that names the broken link:

- ``recall@2m`` (a same-class prediction with score > 0.3 within 2 m of each training target, ego frame) is
  computed from the network output alone, before any file is written;
- the evaluator's numbers pass through ``predictions.json`` and its frames, windows and class handling.

Two effects of the evaluators are expected, not bugs: a class with no ground truth in the fitted keyframes
scores AP 0 (the devkit's rule) and pulls mAP down, and under ``genad``/``vad`` ground truth the ego-aligned
prediction window cannot reach is lost (VAD's global-axis window, quirk Q9 in docs/evaluation.md).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def recall_at(model, items, batch_size: int, distance_m: float = 2.0, min_score: float = 0.3) -> float:
    """Fraction of the items' target boxes with a same-class prediction (score > min_score) within distance_m."""
    import torch

    from genad_model.training.collate import collate
    from genad_model.training.decode import decode

    hits = total = 0
    model.eval()
    with torch.no_grad():
        for j in range(0, len(items), batch_size):
            chunk = items[j:j + batch_size]
            for sample, item in zip(decode(model(collate(chunk).to_batch(with_targets=False))), chunk):
                keep = sample.agent_score > min_score
                xy, label = sample.agent_box[keep, :2], sample.agent_label[keep]
                for box, cls in zip(item["boxes"], item["labels"]):
                    same = xy[label == cls]
                    hits += bool(len(same)) and float(np.linalg.norm(same - box[:2], axis=1).min()) < distance_m
                    total += 1
    model.train()
    return hits / max(total, 1)


def write_predictions(model, items, shards: Path, out: Path, step: int, batch_size: int) -> None:
    """The items' predictions through the evaluator's writer (the format of ``genad-model predict``)."""
    import torch

    from genad_eval.prediction_writer import PredictionWriter
    from genad_model.training.collate import collate
    from genad_model.training.decode import decode
    from genad_model.training.loop import prediction_meta
    from genad_model.training.predict import add_decoded

    model.eval()
    meta = prediction_meta(model.config, shards, step, None, "mean")
    with PredictionWriter(out, meta, decimals=3) as writer, torch.no_grad():
        for j in range(0, len(items), batch_size):
            chunk = items[j:j + batch_size]
            for item, d in zip(chunk, decode(model(collate(chunk).to_batch(with_targets=False)))):
                add_decoded(writer, item["sample_token"], d)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("shards", type=Path)
    parser.add_argument("--keyframes", type=int, default=8, help="the first K keyframes of the train split")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    parser.add_argument("--every", type=int, default=100, help="print losses and recall@2m every N steps")
    parser.add_argument("--out", type=Path, default=Path("overfit_out"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import torch

    from cli.model import build_configs
    from genad_eval.score import score_file
    from genad_model.model import GenAD
    from genad_model.training.collate import collate
    from genad_model.training.data_config import DataConfig
    from genad_model.training.dataset import ShardDataset
    from genad_model.training.schedule import build_optimizer

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    cfg, tcfg = build_configs(args.preset, args.settings, (), {"steps": args.steps, "seed": args.seed}, None)
    data = DataConfig.from_model(cfg, train=False)               # no augmentation, the newest history frames
    dataset = ShardDataset(args.shards, "train", data, seed=args.seed)
    if len(dataset) < args.keyframes:
        raise SystemExit(f"{args.shards}: the train split has {len(dataset)} keyframes, fewer than {args.keyframes}")
    items = [dataset[i] for i in range(args.keyframes)]
    print(f"{args.keyframes} keyframes, {sum(len(i['labels']) for i in items)} target boxes, "
          f"{sum(len(i['map_labels']) for i in items)} map elements")
    model = GenAD(cfg)
    optimizer, scheduler = build_optimizer(model, tcfg.replace(warmup_iters=min(tcfg.warmup_iters, args.steps)),
                                           steps_per_epoch=args.steps, epochs=1)
    model.train()
    t0 = time.perf_counter()
    for step in range(1, args.steps + 1):
        chunk = [items[(step * args.batch_size + i) % args.keyframes] for i in range(args.batch_size)]
        output = model(collate(chunk).to_batch())
        output.loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
        optimizer.step()
        scheduler.step()
        optimizer.zero_grad(set_to_none=True)
        if step % args.every == 0 or step == args.steps:
            terms = {k: round(float(v.detach()), 3) for k, v in output.losses.items() if k in ("det.cls", "det.box",
                                                                                     "map.cls", "map.pts", "plan.reg")}
            print(f"step {step} ({time.perf_counter() - t0:.0f} s): loss {float(output.loss.detach()):.3f} {terms} "
                  f"recall@2m {recall_at(model, items, args.batch_size):.3f}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "predictions.json"
    write_predictions(model, items, args.shards, path, args.steps, args.batch_size)
    report = score_file(path, args.shards, "train", ("genad", "strict"), allow_partial=True)
    for protocol in ("genad", "strict"):
        r = report[protocol]
        det, ap = r["detection"], r["map"]
        present = {c: round(v, 3) for c, v in det["ap_per_class"].items() if det["counts"]["gt"][c]}
        print(f"{protocol}: L2@3s {r['planning']['l2_at_3s']:.3f} m, map mAP {ap['map.mean']:.3f}, detection mAP "
              f"{det['map']:.3f} (AP of the classes present: {present})")
    print(f"predictions: {path}")


if __name__ == "__main__":
    main()
