"""Benchmark ``genad-eval score``: time per section for a nuScenes-val-sized set, every protocol.

Predictions: for every sample 300 agents (the evaluable ground truth boxes, noised, plus random ones) with
6 modes, 100 map elements (the noised ground truth map plus random polylines of 20 points), and a plan. The
file is written sample by sample (it never is in memory as Python objects), at full float64 precision or
rounded to millimetres (``--decimals 3``). Target (issue 10): ≤ 24 s on 2 cores for a val-sized file with every
protocol, reading and validating the file included (measured: ≈ 33 CPU-s in all with the compiled kernels, one
run on idle cores 23.2 s; ≈ 60 CPU-s without; benchmarks/README.md). With ``--predictions`` and the stored map
the ground truth is loaded while the workers read, as ``genad-eval score`` does.

    genad-data synth val/ --scenes 150 --version v1.0-trainval --no-images --workers 2     # 6000 keyframes
    genad-data convert val/ val_shards/ --version v1.0-trainval --no-images --workers 2
    python benchmarks/bench_eval.py --gt val_shards/ --split all                  # full precision, 3.8 GB
    python benchmarks/bench_eval.py --gt val_shards/ --split all --decimals 3 --keep p.json   # mm, kept
    python benchmarks/bench_eval.py --gt val_shards/ --split all --predictions p.json         # reuse a file

``--workers`` (default 2) is passed to the reader and to the scoring, as ``genad-eval score --workers``.

``--map-density N`` makes the ground-truth map nuScenes-dense, in memory only (the shards are unchanged): the
synthetic world's map on VAD's 30 m × 60 m evaluation patch (``map_lidar_*``, what map AP scores against) has
about 10 elements per sample (4.7 dividers, 2.4 crossings, 3.2 boundaries of 5.9 vertices), sparser than
nuScenes' multi-lane roads. Each sample gets copies of its own elements until it has N (``densify_map``):
dividers shifted sideways by ±3.5 m (a lane width), ±7 m, ..., boundaries shifted outward (away from the LiDAR
origin) by 3.5 m, 7 m, ..., each clipped to the patch. N = 25 is our estimate of a nuScenes patch (no published
per-sample count was found: a 60 m × 30 m patch of a 2–4-lane road with its crossings typically shows 10–15
dividers, 2–3 crossings and 6–10 boundary pieces). The predictions are then made from that denser map as
usual (its elements noised, topped up with random ones to ``--map-elements``), and map AP is scored against it.
``--with-pdms`` adds the simulation-based planning score (protocol ``pdms``, docs/pdms.md): its scenes are read
from the shards after the predictions (as ``genad-eval score --protocol all`` does), timed on a line of their
own, and the protocol is scored in the main process after the other sections; its row in the table gives its
time and its stages (scenes stacked, agent replay, reference planner, plan simulation, metrics).
``--json FILE`` writes the report (what ``genad-eval score --json`` writes, without its formatting) to compare
numbers between versions of the evaluator.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

from genad_data.classes import DETECTION_CLASSES, MAP_CLASSES
from genad_eval import baselines
from genad_eval.ground_truth import SampleGT, load_ground_truth
from genad_eval.predictions import load_predictions
from genad_eval.protocols import PROTOCOLS
from genad_eval.score import score


#: VAD's evaluation patch in the lidar ground-plane frame (x right, y forward), metres.
_PATCH = (-15.0, -30.0, 15.0, 30.0)
#: Lateral offset (m) of each copy of a divider or boundary: a lane width.
_LANE_M = 3.5


def _offset(line: np.ndarray, distance: float) -> np.ndarray:
    """The polyline (P, 2) moved by ``distance`` metres along its left normal at every vertex (the normal of the
    mean direction of the vertex's two segments; a negative distance moves it to the right)."""
    seg = np.diff(line, axis=0)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    tangent = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return line + distance * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def densify_map(g: SampleGT, target: int) -> SampleGT:
    """``g`` with copies of its GT map elements on VAD's patch (``map_lidar_*``, lidar ground-plane frame) added
    until it has ``target`` elements (module docstring): round r = 1, 2, ... adds every divider shifted by
    ±r · 3.5 m and every boundary shifted by r · 3.5 m away from the patch centre, clipped to the patch
    (pieces of fewer than 2 points or under 1 m dropped); crossings are not copied. Classes stay in the stored
    order (dividers, crossings, boundaries)."""
    import shapely

    classes = [int(c) for c in np.asarray(g.map_lidar_class).reshape(-1)]
    lines = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in g.map_lidar_points]
    extra: list[tuple[int, np.ndarray]] = []
    patch = shapely.box(*_PATCH)
    for r in range(1, 9):
        for c, line in zip(classes, lines):
            if len(extra) + len(lines) >= target or len(line) < 2 or c == 1:
                continue
            if c == 0:
                shifts = (r * _LANE_M, -r * _LANE_M)
            else:      # outward: to the side of the line away from the patch centre
                mid = line[len(line) // 2]
                left = _offset(line, 1.0)[len(line) // 2] - mid
                shifts = (r * _LANE_M * (1.0 if left @ mid >= 0 else -1.0),)
            for d in shifts:
                clipped = shapely.intersection(shapely.linestrings(_offset(line, d)), patch)
                for part in getattr(clipped, "geoms", [clipped]):
                    pts = shapely.get_coordinates(part)
                    if len(pts) >= 2 and part.length >= 1.0 and len(extra) + len(lines) < target:
                        extra.append((c, pts))
    if not extra:
        return g
    merged = sorted([*zip(classes, lines), *extra], key=lambda e: e[0])       # stable: stored order per class
    dtype = np.asarray(g.map_lidar_class).dtype
    return dataclasses.replace(g, map_lidar_class=np.array([c for c, _ in merged], dtype=dtype),
                               map_lidar_points=tuple(p for _, p in merged))


def _sample(token: str, g: SampleGT, n_agents: int, n_map: int, rng: np.random.Generator,
            decimals: int | None) -> dict:
    """One sample's predictions (numpy arrays, for orjson): the oracle's, noised, topped up with random ones."""
    entry = baselines.oracle({token: g})["results"][token]

    def r(x):
        x = np.asarray(x, dtype=np.float64)
        return np.round(x, decimals) if decimals is not None else x

    def f(x: float) -> float:
        return round(float(x), decimals) if decimals is not None else float(x)

    agents = []
    for a in entry["agents"][:n_agents]:
        base = np.asarray(a["trajectories"][0])
        agents.append({**a, "center": r(np.asarray(a["center"]) + rng.normal(0, 0.2, 3)), "size": r(a["size"]),
                       "yaw": f(a["yaw"]), "velocity": r(a["velocity"]), "score": f(rng.uniform(0.3, 1.0)),
                       "trajectories": r(base[None] + rng.normal(0, 0.5, (6, 6, 2))),
                       "trajectory_scores": r(np.ones(6) / 6)})
    extra = n_agents - len(agents)
    if extra > 0:
        centers = rng.uniform([-30, -15, 0.5], [30, 15, 1.5], (extra, 3))
        trajs = r(centers[:, None, None, :2] + np.cumsum(rng.normal(0, 1, (extra, 6, 6, 2)), axis=2))
        yaws, scores = rng.uniform(-3, 3, extra), rng.uniform(0.0, 0.5, extra)
        vels, labels = r(rng.normal(0, 2, (extra, 2))), rng.integers(10, size=extra)
        centers, size, mode_scores = r(centers), np.array([1.9, 4.5, 1.6]), r(np.ones(6) / 6)
        agents += [{"center": centers[i], "size": size, "yaw": f(yaws[i]), "velocity": vels[i],
                    "label": DETECTION_CLASSES[labels[i]], "score": f(scores[i]), "trajectories": trajs[i],
                    "trajectory_scores": mode_scores} for i in range(extra)]
    elements = [{**e, "points": r(np.asarray(e["points"]) + rng.normal(0, 0.2, (len(e["points"]), 2))),
                 "score": f(rng.uniform(0.3, 1.0))} for e in entry["map"][:n_map]]
    extra = n_map - len(elements)
    if extra > 0:
        starts = rng.uniform([-15, -30], [15, 30], (extra, 2))
        lines = r(starts[:, None] + np.cumsum(rng.normal(0, 1.0, (extra, 20, 2)), axis=1))
        labels, scores = rng.integers(3, size=extra), rng.uniform(0, 0.5, extra)
        elements += [{"label": MAP_CLASSES[labels[i]], "score": f(scores[i]), "points": lines[i]} for i in range(extra)]
    plan = r(np.asarray(entry["plan"]) + rng.normal(0, 0.3, (6, 2)))
    return {"plan": plan, "agents": agents, "map": elements}


def write_predictions(path: Path, gt: dict[str, SampleGT], n_agents: int, n_map: int, seed: int = 0,
                      decimals: int | None = None) -> None:
    """Write a predictions.json for every sample of ``gt``, one sample at a time (compact, as write_json)."""
    rng = np.random.default_rng(seed)
    meta = {"format": "genad.predictions", "version": 1, "method": "noised-oracle", "frame": "ego",
            "uses_ego_status": False, "uses_gt_command": False}
    with open(path, "wb") as fh:
        fh.write(b'{"meta":' + orjson.dumps(meta) + b',"results":{')
        for i, (token, g) in enumerate(gt.items()):
            entry = _sample(token, g, n_agents, n_map, rng, decimals)
            fh.write((b"," if i else b"") + orjson.dumps(token) + b":"
                     + orjson.dumps(entry, option=orjson.OPT_SERIALIZE_NUMPY))
        fh.write(b"}}")


def _cpu_s() -> float:
    """User + system CPU seconds of this process and of its finished child processes."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _own_cpu_s() -> float:
    """User + system CPU seconds of this process alone."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def _describe(loaded: dict, args) -> None:
    """Print the ground truth's loading time and map density; with ``--map-density``, make its map dense."""
    gt = loaded["gt"]
    print(f"ground truth     {loaded['s']:8.1f} s   ({len(gt)} samples of split {args.split!r} from the shards, "
          f"{loaded['cpu']:.1f} CPU-s{'; while the workers read' if args.predictions and not args.map_density else ''})")
    counts = np.array([len(g.map_lidar_class) for g in gt.values()])
    if args.map_density:
        t0 = time.perf_counter()
        gt = loaded["gt"] = {t: densify_map(g, args.map_density) for t, g in gt.items()}
        before, counts = counts, np.array([len(g.map_lidar_class) for g in gt.values()])
        print(f"map density      {time.perf_counter() - t0:8.1f} s   ({before.mean():.1f} → {counts.mean():.1f} GT "
              f"elements per sample on VAD's patch; not counted in the total)")
    per_class = np.bincount(np.concatenate([np.asarray(g.map_lidar_class, int) for g in gt.values()]), minlength=3)
    vertices = np.mean([len(p) for g in gt.values() for p in g.map_lidar_points])
    shares = ", ".join(f"{n / len(gt):.1f} {c}" for c, n in zip(MAP_CLASSES, per_class))
    print(f"GT map           {counts.mean():.1f} elements per sample ({shares}), {vertices:.1f} vertices each")


def _peak_rss_gib() -> tuple[float, float]:
    """Peak resident set size (GiB) of this process and of its largest (waited-for) child process."""
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
            resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gt", type=Path, required=True, help="shards folder")
    parser.add_argument("--split", default="val")
    parser.add_argument("--agents", type=int, default=300)
    parser.add_argument("--map-elements", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2, help="processes for reading and scoring")
    parser.add_argument("--samples", type=int, default=None, help="predict only the first N samples (the rest missing)")
    parser.add_argument("--decimals", type=int, default=None, help="round the numbers (3: millimetres); default full precision")
    parser.add_argument("--keep", type=Path, default=None, help="write the predictions here (kept) instead of a temp folder")
    parser.add_argument("--predictions", type=Path, default=None, help="score this file instead of writing one")
    parser.add_argument("--map-density", type=int, default=None, metavar="N",
                        help="GT map elements per sample on VAD's patch, in memory (module docstring; 25: nuScenes-like)")
    parser.add_argument("--json", type=Path, default=None, help="write the report here (to compare numbers)")
    parser.add_argument("--with-pdms", action="store_true",
                        help="also the pdms protocol (its scenes read from the shards; its own row)")
    args = parser.parse_args()

    from genad_data.shards.reader import Shards

    # As genad-eval score does (score_file): with a given file and the stored map, the ground truth is loaded in
    # this process while the workers read the predictions; otherwise first (it is needed to write them).
    overlap = args.predictions is not None and not args.map_density
    t0 = time.perf_counter()
    shards = Shards.open(args.gt)
    known = set(shards.read(columns=["sample_token"]).column("sample_token").to_pylist())
    evaluated = set(shards.read(columns=["sample_token"], split=args.split).column("sample_token").to_pylist())
    tokens_s = time.perf_counter() - t0
    loaded: dict = {}

    def ground_truth() -> None:
        t, c = time.perf_counter(), _own_cpu_s()
        loaded["gt"] = load_ground_truth(args.gt, args.split)
        loaded["s"], loaded["cpu"] = time.perf_counter() - t, _own_cpu_s() - c

    if not overlap:
        ground_truth()
        _describe(loaded, args)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.predictions or args.keep or Path(tmp) / "predictions.json"
        if args.predictions is None:
            gt = loaded["gt"]
            predicted = dict(list(gt.items())[:args.samples]) if args.samples else gt
            print(f"writing predictions for {len(predicted)} samples ({args.agents} agents × 6 modes, "
                  f"{args.map_elements} map elements, {'full precision' if args.decimals is None else f'{args.decimals} decimals'}) ...")
            t0 = time.perf_counter()
            write_predictions(path, predicted, args.agents, args.map_elements, decimals=args.decimals)
            print(f"generate/write   {time.perf_counter() - t0:8.1f} s")
        print(f"predictions.json: {path.stat().st_size / 1e9:.2f} GB")
        rss_before = _peak_rss_gib()[0]
        t0, cpu0 = time.perf_counter(), _cpu_s()
        predictions, info = load_predictions(path, known, evaluated, allow_partial=args.samples is not None,
                                             workers=args.workers, meanwhile=ground_truth if overlap else None)
        load_s, load_cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    if overlap:
        _describe(loaded, args)
    gt = loaded["gt"]
    gt_s = tokens_s + (0.0 if overlap else loaded["s"])
    rss_load = _peak_rss_gib()
    print(f"load+validate    {load_s:8.1f} s   ({len(predictions.results)} samples, {load_cpu:.1f} CPU-s"
          f"{' with the ground truth' if overlap else ''}, {os.cpu_count()} CPUs, {args.workers} workers; peak RSS "
          f"{rss_load[0]:.2f} GiB main (before loading {rss_before:.2f}), {rss_load[1]:.2f} GiB largest worker; "
          f"load average {os.getloadavg()[0]:.1f})")
    protocols, scenes, scenes_s, scenes_cpu = list(PROTOCOLS), None, 0.0, 0.0
    if args.with_pdms:
        from genad_eval.pdms.shard_scenes import load_pdms_scenes
        from genad_eval.score import PDMS

        t0, cpu0 = time.perf_counter(), _cpu_s()
        scenes = load_pdms_scenes(args.gt, args.split)
        scenes_s, scenes_cpu = time.perf_counter() - t0, _cpu_s() - cpu0
        protocols.append(PDMS)
        print(f"pdms scenes      {scenes_s:8.1f} s   ({len(scenes)} scenes from the shards' pdms_* columns, "
              f"{scenes_cpu:.1f} CPU-s)")
    t0, cpu0 = time.perf_counter(), _cpu_s()
    report = score(predictions, gt, protocols, info, workers=args.workers, pdms_scenes=scenes)
    scoring, scoring_cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    seconds = report["meta"]["seconds"]
    sections = ("planning", "motion", "detection", "map")
    print(f"{'protocol':12s}" + "".join(f"{s:>12s}" for s in sections))
    for name, secs in seconds.items():
        if args.with_pdms and name == PDMS:
            stages = ", ".join(f"{k} {v:.2f}" for k, v in secs.items())
            res = report[PDMS]["pdms"]
            print(f"{name:12s}{sum(secs.values()):12.2f} s in all ({stages}; {res['valid_samples']} of "
                  f"{res['samples']} samples scored, PDMS {res['pdms']:.3f})")
            continue
        print(f"{name:12s}" + "".join(f"{secs.get(s, 0.0):12.2f}" for s in sections))
    if args.json:
        args.json.write_text(json.dumps(report, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x),
                                        sort_keys=True))
    rss_end = _peak_rss_gib()
    first = "shard tokens" if overlap else "tokens + ground truth"
    pdms_part = f" + pdms scenes {scenes_s:.1f} s" if args.with_pdms else ""
    print(f"{first} {gt_s:.1f} s + load+validate {load_s:.1f} s{pdms_part} + scoring {scoring:.1f} s "
          f"({scoring_cpu:.1f} CPU-s) = total {gt_s + load_s + scenes_s + scoring:.1f} s, "
          f"{load_cpu + scenes_cpu + scoring_cpu + (0.0 if overlap else loaded['cpu']):.1f} CPU-s after the tokens "
          f"(sections with the same settings are computed once); "
          f"peak RSS {rss_end[0]:.2f} GiB main, {rss_end[1]:.2f} GiB largest worker; load average "
          f"{os.getloadavg()[0]:.1f} (other work on the machine slows every number)")


if __name__ == "__main__":
    main()
