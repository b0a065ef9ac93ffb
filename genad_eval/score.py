"""The entry point of scoring: predictions + ground truth → the metrics report of every protocol."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from genad_eval import detection, map_ap, motion, planning
from genad_eval.ground_truth import SampleGT, load_ground_truth
from genad_eval.predictions import SECTIONS, Predictions, load_predictions
from genad_eval.protocols import PROTOCOLS


def score(predictions: Predictions, gt: dict[str, SampleGT], protocols: Sequence[str], info: dict | None = None,
          workers: int = 1) -> dict:
    """``{"meta": {...}, "<protocol>": {"settings", "planning", "motion", "map", "detection"}}``; a section
    that was not submitted is absent and ``meta["not_submitted"]`` names it."""
    tokens = sorted(predictions.results)
    samples = [(gt[t], predictions.results[t]) for t in tokens]
    report: dict = {"meta": {
        "method": predictions.meta.get("method", ""), "frame": predictions.frame, "samples": len(tokens),
        "missing": (info or {}).get("missing", 0), "ignored": (info or {}).get("ignored", 0),
        "submitted": list(predictions.sections),
        "not_submitted": [s for s in SECTIONS if s not in predictions.sections],
        "uses_ego_status": predictions.meta.get("uses_ego_status"), "uses_gt_command": predictions.meta.get("uses_gt_command"),
        "protocols": list(protocols), "seconds": {}}}
    frame = predictions.frame
    cache: dict = {}   # protocols often share a section's settings (e.g. VAD's map AP): compute it once

    def run(section: str, settings, fn, pairs):
        key = (section, settings)
        if key not in cache:
            cache[key] = fn(pairs, frame, settings)
        return cache[key]

    for name in protocols:
        p = PROTOCOLS[name]
        section: dict = {"settings": p.settings()}
        seconds: dict = {}
        if "plan" in predictions.sections:
            t0 = time.perf_counter()
            section["planning"] = run("planning", p.planning, planning.evaluate_planning,
                                      [(g, s.plan) for g, s in samples])
            seconds["planning"] = time.perf_counter() - t0
        if "agents" in predictions.sections:
            pairs = [(g, s.agents) for g, s in samples]
            t0 = time.perf_counter()
            section["motion"] = run("motion", p.motion, motion.evaluate_motion, pairs)
            seconds["motion"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            section["detection"] = run("detection", p.detection, detection.evaluate_detection, pairs)
            seconds["detection"] = time.perf_counter() - t0
        if "map" in predictions.sections:
            t0 = time.perf_counter()
            section["map"] = run("map", p.map, lambda pr, fr, st: _map_with_curves(pr, fr, st, workers),
                                 [(g, s.map) for g, s in samples])
            seconds["map"] = time.perf_counter() - t0
        report["meta"]["seconds"][name] = seconds
        report[name] = section
    return report


def _map_with_curves(pairs, frame: str, settings, workers: int) -> dict:
    """Map metrics plus ``_pr_curves`` ("<class> @ <threshold> m" → (recall, precision)) for the plots."""
    ev = map_ap.evaluate_map_detailed(pairs, frame, settings, workers=workers)
    curves = {f"{cls} @ {thr:g} m": (c.recall, c.precision) for cls, by_thr in ev.curves.items()
              for thr, c in by_thr.items()}
    return {**ev.metrics, "_pr_curves": curves}


def score_file(predictions_path: Path, gt_path: Path, split: str = "val", protocols: Sequence[str] = ("genad",),
               allow_partial: bool = False, workers: int = 1) -> dict:
    """Validate ``predictions_path`` against the shards' tokens, load the ground truth of ``split`` and score;
    ``workers`` processes read the predictions and compute map AP."""
    from genad_data.shards.reader import Shards

    shards = Shards.open(gt_path)
    known = set(shards.read(columns=["sample_token"]).column("sample_token").to_pylist())
    gt = load_ground_truth(gt_path, split)
    predictions, info = load_predictions(predictions_path, known, set(gt), allow_partial=allow_partial,
                                         workers=workers)
    return score(predictions, gt, protocols, info, workers=workers)
