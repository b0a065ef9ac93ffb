"""Benchmark ``genad-eval score``: time per section for a nuScenes-val-sized set, every protocol.

Predictions: for every sample 300 agents (the evaluable ground truth boxes, noised, plus random ones) with
6 modes, 100 map elements of 20 points (noised ground truth plus random polylines), and a plan. Target:
under 60 s on 2 cores for 6019 samples with every protocol.

    genad-data synth /tmp/val --scenes 150 --version v1.0-trainval --no-images --workers 2
    genad-data convert /tmp/val /tmp/val_shards --version v1.0-trainval --no-images --workers 2
    python benchmarks/bench_eval.py --gt /tmp/val_shards --split all
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from genad_data.atomic_io import write_json
from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_eval import baselines
from genad_eval.ground_truth import load_ground_truth
from genad_eval.protocols import PROTOCOLS
from genad_eval.score import score_file


def _predictions(gt: dict, n_agents: int, n_map: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    doc = baselines.oracle(gt)
    for entry in doc["results"].values():
        entry["plan"] = (np.asarray(entry["plan"]) + rng.normal(0, 0.3, (6, 2))).tolist()
        agents = entry["agents"][:n_agents]
        for a in agents:
            a["center"] = (np.asarray(a["center"]) + rng.normal(0, 0.2, 3)).tolist()
            a["score"] = float(rng.uniform(0.3, 1.0))
            base = np.asarray(a["trajectories"][0])
            a["trajectories"] = (base[None] + rng.normal(0, 0.5, (6, 6, 2))).tolist()
            a["trajectory_scores"] = (np.ones(6) / 6).tolist()
        while len(agents) < n_agents:
            c = rng.uniform([-30, -15, 0.5], [30, 15, 1.5])
            traj = c[:2] + np.cumsum(rng.normal(0, 1, (6, 6, 2)), axis=1)
            agents.append({"center": c.tolist(), "size": [1.9, 4.5, 1.6], "yaw": float(rng.uniform(-3, 3)),
                           "velocity": rng.normal(0, 2, 2).tolist(), "label": DETECTION_CLASSES[int(rng.integers(10))],
                           "score": float(rng.uniform(0.0, 0.5)), "trajectories": traj.tolist(),
                           "trajectory_scores": (np.ones(6) / 6).tolist()})
        entry["agents"] = agents
        elements = entry["map"][:n_map]
        for e in elements:
            e["points"] = (np.asarray(e["points"]) + rng.normal(0, 0.2, (len(e["points"]), 2))).tolist()
            e["score"] = float(rng.uniform(0.3, 1.0))
        while len(elements) < n_map:
            start = rng.uniform([-15, -30], [15, 30])
            pts = start + np.cumsum(rng.normal(0, 1.0, (20, 2)), axis=0)
            elements.append({"label": MAP_CLASSES[int(rng.integers(3))], "score": float(rng.uniform(0, 0.5)),
                             "points": pts.tolist()})
        entry["map"] = elements
    return doc


def _rounded(x):
    """Numbers to millimetres (what a model's float32 output needs), as JSON writers usually do."""
    if isinstance(x, float):
        return round(x, 3)
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    return x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gt", type=Path, required=True, help="shards folder")
    parser.add_argument("--split", default="val")
    parser.add_argument("--agents", type=int, default=300)
    parser.add_argument("--map-elements", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--samples", type=int, default=None, help="score only the first N samples (the rest missing)")
    args = parser.parse_args()

    gt = load_ground_truth(args.gt, args.split)
    if args.samples:
        gt = dict(list(gt.items())[:args.samples])
    print(f"{len(gt)} samples; writing predictions ({args.agents} agents × 6 modes, {args.map_elements} map elements) ...")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "predictions.json"
        doc = _predictions(gt, args.agents, args.map_elements, seed=0)
        write_json(path, _rounded(doc))
        del doc
        print(f"predictions.json: {path.stat().st_size / 1e9:.2f} GB")
        t0 = time.perf_counter()
        report = score_file(path, args.gt, split=args.split, protocols=list(PROTOCOLS), workers=args.workers,
                            allow_partial=bool(args.samples))
        total = time.perf_counter() - t0
    seconds = report["meta"]["seconds"]
    sections = ("planning", "motion", "detection", "map")
    print(f"{'protocol':12s}" + "".join(f"{s:>12s}" for s in sections))
    for name, secs in seconds.items():
        print(f"{name:12s}" + "".join(f"{secs.get(s, 0.0):12.2f}" for s in sections))
    scoring = sum(sum(v.values()) for v in seconds.values())
    print(f"scoring {scoring:.1f} s; loading and validating {total - scoring:.1f} s; total {total:.1f} s "
          f"({args.workers} workers for map AP; sections with the same settings are computed once)")


if __name__ == "__main__":
    main()
