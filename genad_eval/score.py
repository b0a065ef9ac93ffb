"""The entry point of scoring: predictions + ground truth → the metrics report of every protocol."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Final, Sequence

from genad_eval import detection, map_ap, motion, planning
from genad_eval.ground_truth import SampleGT, load_ground_truth
from genad_eval.predictions import SECTIONS, PredictionError, Predictions, load_predictions
from genad_eval.protocols import PROTOCOLS


#: The simulation-based planning score: a protocol of its own (docs/pdms.md), scored from the plans alone.
PDMS: Final[str] = "pdms"


def score(predictions: Predictions, gt: dict[str, SampleGT], protocols: Sequence[str], info: dict | None = None,
          workers: int = 1, pdms_scenes: dict | None = None) -> dict:
    """``{"meta": {...}, "<protocol>": {"settings", "planning", "motion", "map", "detection"}}``; a section
    that was not submitted is absent and ``meta["not_submitted"]`` names it. Protocol ``pdms``:
    ``{"settings", "pdms"}`` from the plans and ``pdms_scenes`` (token → PdmsScene)."""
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

    worker_seconds: dict = {}    # (section, settings) → seconds in the worker that computed it

    def run(section: str, settings, fn, pairs):
        key = (section, settings)
        if key not in cache:
            cache[key] = fn(pairs, frame, settings)
        return cache[key]

    def took(section: str, settings, t0: float) -> float:
        """Seconds of a section: its worker's, the first time a section computed in parallel is used."""
        return worker_seconds.pop((section, settings), time.perf_counter() - t0)

    if workers > 1:       # every section's evaluations side by side in forked processes
        for key, (metrics, seconds) in _sections_in_parallel(predictions, samples, protocols, workers).items():
            cache[key], worker_seconds[key] = metrics, seconds
    for section, many in _MANY.items():
        if _FIELD[section] in predictions.sections and not any(k[0] == section for k in cache):
            # every protocol's settings of the section at once (they share much of the work)
            settings = _distinct([getattr(PROTOCOLS[n], section) for n in protocols if n != PDMS])
            t0 = time.perf_counter()
            results = many([(g, getattr(s, _FIELD[section])) for g, s in samples], frame, settings)
            for i, (st, metrics) in enumerate(zip(settings, results)):
                cache[(section, st)] = metrics
                worker_seconds[(section, st)] = time.perf_counter() - t0 if i == 0 else 0.0

    for name in protocols:
        if name == PDMS:
            report[name] = _pdms_section(predictions, samples, pdms_scenes)
            report["meta"]["seconds"][name] = report[name]["pdms"].get("_seconds", {})
            continue
        p = PROTOCOLS[name]
        section: dict = {"settings": p.settings()}
        seconds: dict = {}
        if "plan" in predictions.sections:
            t0 = time.perf_counter()
            section["planning"] = cache[("planning", p.planning)]
            seconds["planning"] = took("planning", p.planning, t0)
        if "agents" in predictions.sections:
            t0 = time.perf_counter()
            section["motion"] = cache[("motion", p.motion)]
            seconds["motion"] = took("motion", p.motion, t0)
            t0 = time.perf_counter()
            section["detection"] = cache[("detection", p.detection)]
            seconds["detection"] = took("detection", p.detection, t0)
        if "map" in predictions.sections:
            t0 = time.perf_counter()
            section["map"] = run("map", p.map, lambda pr, fr, st: _map_with_curves(pr, fr, st, workers),
                                 [(g, s.map) for g, s in samples])
            seconds["map"] = took("map", p.map, t0)
        report["meta"]["seconds"][name] = seconds
        report[name] = section
    return report


#: The sections whose evaluations of several settings share work: evaluated for all settings at once.
_MANY = {"planning": planning.evaluate_planning_many, "motion": motion.evaluate_motion_many,
         "detection": detection.evaluate_detection_many}
#: The predictions' section each of them scores (also the SamplePrediction field that holds it).
_FIELD = {"planning": "plan", "motion": "agents", "detection": "agents"}
#: (frame, {section: pairs}) of the parallel pre-pass, inherited by the forked workers.
_PASS: tuple | None = None
#: The order in which the parallel jobs are handed out: the longest first (the motion matching of every
#: protocol and the nuScenes detection evaluations take seconds each on a val-sized set), the map AP batches (a
#: fraction of a second each) last, so that they fill both workers to the end.
_JOB_ORDER = {"motion": 0, "detection": 1, "planning": 2, "map": 3}


def _sections_in_parallel(predictions: Predictions, samples, protocols: Sequence[str], workers: int) -> dict:
    """``{(section, settings): (metrics, seconds)}`` of every distinct planning / motion / detection / map
    evaluation the protocols ask for, computed in ``workers`` forked processes side by side: every planning
    settings together one job, every motion settings another and every detection settings a third
    (``_MANY``), map AP one job per batch of samples (``map_ap.score_batch``, combined here in sample order).
    Each is a pure function of the samples: the same numbers as in one process. ``seconds``: the worker's
    seconds (summed over a map AP's batches; a job of several settings under its first, 0 for the others).
    Empty where fork is not available."""
    import multiprocessing

    from genad_eval.prediction_reader import worker_pool

    global _PASS
    if "fork" not in multiprocessing.get_all_start_methods():
        return {}
    pairs = {}
    if "plan" in predictions.sections:
        pairs["planning"] = [(g, s.plan) for g, s in samples]
    if "agents" in predictions.sections:
        pairs["motion"] = pairs["detection"] = [(g, s.agents) for g, s in samples]
    if "map" in predictions.sections:
        pairs["map"] = [(g, s.map) for g, s in samples]
    evaluations = []
    for name in protocols:
        if name == PDMS:
            continue
        p = PROTOCOLS[name]
        for section, settings in (("planning", p.planning), ("motion", p.motion), ("detection", p.detection),
                                  ("map", p.map)):
            if section in pairs and (section, settings) not in evaluations:
                evaluations.append((section, settings))
    jobs = []
    together = {section: tuple(st for sec, st in evaluations if sec == section) for section in _MANY}
    for section, settings in evaluations:
        if section == "map":
            jobs += [(section, settings, span) for span in map_ap.batch_spans(len(samples))]
    for section, settings in together.items():      # one job each: every settings at once (_MANY)
        if settings:
            jobs.append((section, settings, None))
    jobs.sort(key=lambda job: _JOB_ORDER[job[0]])          # stable: the protocols' order within a section
    if len(jobs) < 2:
        return {}
    _PASS = (predictions.frame, pairs)
    try:
        with worker_pool(min(workers, len(jobs))) as pool:
            done = dict(pool.imap_unordered(_run_job, list(enumerate(jobs)), chunksize=1))
    finally:
        _PASS = None
    out = {}
    for section, settings in evaluations:
        if section in _MANY:
            i = next(i for i, job in enumerate(jobs) if job[0] == section)
            k = together[section].index(settings)
            out[(section, settings)] = (done[i][0][k], done[i][1] if k == 0 else 0.0)
            continue
        mine = [i for i, job in enumerate(jobs) if job[:2] == (section, settings)]
        if section == "map":
            ev = map_ap.combine_batches([done[i][0] for i in mine], settings)
            out[(section, settings)] = (_map_metrics(ev), sum(done[i][1] for i in mine))
        else:
            out[(section, settings)] = done[mine[0]]
    return out


def _distinct(items: list) -> list:
    return list(dict.fromkeys(items))


def _run_job(job: tuple[int, tuple]) -> tuple[int, tuple[object, float]]:
    index, (section, settings, span) = job
    frame, pairs = _PASS
    t0 = time.perf_counter()
    if section == "map":
        result = map_ap.score_batch(pairs["map"], frame, settings, span)
    else:
        result = _MANY[section](pairs[section], frame, settings)
    return index, (result, time.perf_counter() - t0)


def _pdms_section(predictions: Predictions, samples, scenes: dict | None) -> dict:
    from genad_eval.pdms.section import evaluate_pdms, settings_dict

    if "plan" not in predictions.sections:
        raise PredictionError("protocol pdms scores plans, and the predictions have none")
    if scenes is None:
        raise ValueError("protocol pdms needs the scenes of the shards (score_file loads them)")
    pairs = [(g, scenes[g.token], s.plan) for g, s in samples]
    return {"settings": settings_dict(), "pdms": evaluate_pdms(pairs, predictions.frame)}


def _map_with_curves(pairs, frame: str, settings, workers: int) -> dict:
    """Map metrics plus ``_pr_curves`` ("<class> @ <threshold> m" → (recall, precision)) for the plots."""
    return _map_metrics(map_ap.evaluate_map_detailed(pairs, frame, settings, workers=workers))


def _map_metrics(ev: map_ap.MapEvaluation) -> dict:
    """``_map_with_curves`` of an evaluation."""
    curves = {f"{cls} @ {thr:g} m": (c.recall, c.precision) for cls, by_thr in ev.curves.items()
              for thr, c in by_thr.items()}
    return {**ev.metrics, "_pr_curves": curves}


def score_file(predictions_path: Path | str, gt_path: Path | str | None = None, split: str = "val",
               protocols: Sequence[str] = ("genad",), allow_partial: bool = False, workers: int = 1) -> dict:
    """Validate ``predictions_path`` against the shards' tokens, load the ground truth of ``split`` (while the
    workers read the predictions) and score; ``workers`` processes read the predictions and score. ``gt_path`` None: the shards named by the
    predictions' ``meta.shards`` (``shards_from_meta``)."""
    from genad_data.shards.reader import Shards

    if gt_path is None:
        gt_path = shards_from_meta(predictions_path)
    shards = Shards.open(gt_path)
    known = set(shards.read(columns=["sample_token"]).column("sample_token").to_pylist())
    evaluated = set(shards.read(columns=["sample_token"], split=split).column("sample_token").to_pylist())
    loaded: dict = {}

    def ground_truth() -> None:          # while the workers read the predictions (this process waits then)
        loaded["gt"] = load_ground_truth(gt_path, split)

    predictions, info = load_predictions(predictions_path, known, evaluated, allow_partial=allow_partial,
                                         workers=workers, meanwhile=ground_truth)
    gt = loaded["gt"]
    if set(gt) != evaluated:             # the same rows (one filter); a mismatch would be a bug
        raise RuntimeError("the ground truth does not cover the tokens of the split")
    scenes = None
    if PDMS in protocols:
        from genad_eval.pdms.shard_scenes import load_pdms_scenes
        scenes = load_pdms_scenes(gt_path, split)
    return score(predictions, gt, protocols, info, workers=workers, pdms_scenes=scenes)


def shards_from_meta(predictions_path: Path | str) -> Path:
    """The shards folder named by ``meta.shards`` of a predictions file: its ``path`` (a relative one against
    the current directory, then against the predictions file's folder) whose ``manifest.json`` has the SHA-256
    ``manifest_sha256``. PredictionError (ending in "pass --gt") when the entry is absent, no such folder
    exists or its manifest differs; ShardError when the folder's shards cannot be opened."""
    from genad_data.shards.reader import MANIFEST, Shards
    from genad_eval.prediction_writer import read_shards_meta

    path = Path(predictions_path)
    found = read_shards_meta(read_meta(path), str(path))
    if found is None:
        raise PredictionError(f"{path}: meta has no 'shards' entry naming the shards it was made from; pass --gt")
    given, digest = found
    folder = Path(given)
    candidates = [folder] if folder.is_absolute() else list(dict.fromkeys([folder, path.parent / folder]))
    present = [c for c in candidates if (c / MANIFEST).is_file()]
    if not present:
        raise PredictionError(f"{path}: meta.shards.path {given!r}: no shards folder (manifest.json) at "
                              f"{' or '.join(map(str, candidates))}; pass --gt")
    actual = {c: Shards.open(c).manifest_sha256() for c in present}
    for c in present:
        if actual[c] == digest:
            return c
    c = present[0]
    raise PredictionError(f"{path}: meta.shards.manifest_sha256 is {digest}, but {c / MANIFEST} has {actual[c]} "
                          f"(the shards changed since the predictions were written); pass --gt to score against "
                          f"them anyway")


def read_meta(predictions_path: Path | str) -> dict:
    """The ``meta`` of a predictions file, checked as the evaluator checks it (format, version, frame, method,
    repeated keys); read from the bytes before ``results`` where the file has the writer's layout, else by
    parsing the whole file."""
    from genad_eval import json_members
    from genad_eval.prediction_format import _check_document, _loads, _repeated_keys
    from genad_eval.predictions import read_bytes

    path = Path(predictions_path)
    head = data = None
    buf = json_members.open_map(path)
    if buf is not None:
        try:
            found = json_members.read_head(buf)
        finally:
            buf.close()
        if found is not None:
            try:
                data = found[0] + b"}}"
                head = _loads(data)
            except ValueError:
                head = None
    if head is None:
        data = read_bytes(path)
        try:
            head = _loads(data)
        except ValueError as exc:
            raise PredictionError(f"{path}: not a JSON file ({exc})") from None
    return _check_document(path, head, _repeated_keys(data))[0]
