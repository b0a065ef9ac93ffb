"""Why the logged (human) path does not score PDMS 1: every sample where it does not, grouped by cause.

Scores the logged ego path of every sample that ``genad-eval score --protocol pdms`` scores (the scene
continues for the whole 3 s; the plan is the oracle baseline's: the ego origin's logged positions at
0.5 … 3.0 s, ego frame, headings derived by the central-chord rule) and groups every sample with
PDMS < ``--threshold`` (0.95) or any sub-metric < 1 by one cause, checked in this order:

* ``NC``, ``DAC``, ``TTC``: the sub-metric is below 1 (the deciding 0.1 s step is in the per-sample table);
* ``C``: a comfort bound is exceeded (the signals that fail are named);
* ``EP``, the log is slower than the reference: the log's path is shorter than the reference's by more than
  ``--tolerance`` (0.5 m) over the 3 s; split into "keeps or gains speed" (its last 0.5 s is at least as fast,
  less 0.5 m/s, as its current speed: it cruises below the reference's target) and "slows down" (without
  coming to rest, so no virtual stop applies);
* ``EP``, the log is as fast but progresses less along the route centreline (lateral offset, lane change);
* ``EP``, the simulated log lags its own waypoints (tracking) by more than the tolerance.

Within NC, DAC and TTC the cause says whether the logged path itself fails (its 0.1 s reference scored without
the tracker: positions and chord headings, speed from the positions) or only its simulation. Columns: speeds
are path lengths over the 3 s (the logged waypoints from the origin; the reference planner's simulated
states); progress is raw progress along the route (the simulated log, the reference); tracking error is the
largest distance between the simulated log and its 0.1 s reference; "turning" the share of samples whose
simulated yaw rate exceeds 0.3 rad/s. ``--fallback-speed`` rescores with another reference target speed
(NAVSIM's fallback: 15 m/s) to measure how much of the EP gap is the target speed; ``--logged-headings``
gives the plan the logged yaw instead of derived headings.

    OMP_NUM_THREADS=1 python benchmarks/pdms_logged_path.py --gt SHARDS_DIR [--split val] [--samples FILE.jsonl]
"""
from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from genad_eval.frames import gt_plan_path
from genad_eval.ground_truth import load_ground_truth
from genad_eval.pdms.constants import PdmsSettings
from genad_eval.pdms.interpolation import plan_reference
from genad_eval.pdms.metrics import comfort_signals, evaluate_trajectories
from genad_eval.pdms.observation import replay_agents
from genad_eval.pdms.paths import Paths
from genad_eval.pdms.scene import SceneBatch
from genad_eval.pdms.score import score_pdms
from genad_eval.pdms.shard_scenes import load_pdms_scenes
from genad_eval.pdms.tracker import SimStates

SUB_METRICS = ("nc", "dac", "ep", "ttc", "comfort")
#: a sample "turns" where the simulated yaw rate exceeds this somewhere in the 3 s (rad/s)
TURNING_RADPS = 0.3


def _path_length(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Length (m) of polylines given as (S, T) coordinates."""
    return np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)).sum(axis=1)


def _failing_comfort(states, index: int, settings: PdmsSettings) -> list[str]:
    """Names of the comfort signals outside their bounds for one sample's simulated states."""
    one = states.take(np.array([index]))
    sig = comfort_signals(one, settings.grid.dt_s, settings.scoring.comfort)
    b = settings.scoring.comfort
    lim = {"lon_accel": b.lon_accel_mps2, "lat_accel": b.lat_accel_mps2, "jerk": b.jerk_mps3,
           "lon_jerk": b.lon_jerk_mps3, "yaw_accel": b.yaw_accel_radps2, "yaw_rate": b.yaw_rate_radps}
    return [k for k, (lo, hi) in lim.items() if not ((lo < np.round(sig[k], 8)) & (np.round(sig[k], 8) < hi)).all()]


def untracked_states(plans: np.ndarray, settings: PdmsSettings) -> SimStates:
    """The plans' 0.1 s references (positions, headings) as states (S, T), without the tracker: the speed is the
    forward difference of the positions (the last step's repeated); accelerations, steering and yaw terms 0."""
    ref = plan_reference(plans, settings.grid)
    step = np.hypot(np.diff(ref[..., 0], axis=1), np.diff(ref[..., 1], axis=1)) / settings.grid.dt_s
    speed = np.concatenate([step, step[:, -1:]], axis=1)
    z = np.zeros_like(speed)
    return SimStates(ref[..., 0], ref[..., 1], ref[..., 2], speed, z, z, z, z, z, z, z)


def analyse(shards: Path, split: str, settings: PdmsSettings, threshold: float, tolerance: float,
            logged_headings: bool) -> tuple[dict, list[dict]]:
    """(summary, per-sample rows) of the logged path on the shards (module docstring)."""
    gt = load_ground_truth(shards, split)
    scenes = load_pdms_scenes(shards, split)
    tokens = sorted(t for t, g in gt.items() if np.asarray(g.ego_future_mask, bool).all())
    plans = np.stack([gt_plan_path(gt[t], "ego") for t in tokens])
    if logged_headings:
        plans = np.concatenate([plans, np.stack([gt[t].ego_future_poses[:, 2] for t in tokens])[..., None]], 2)
    res = score_pdms([scenes[t] for t in tokens], plans, settings)
    rows = res.rows
    horizon = settings.grid.horizon_s
    dt_k = settings.grid.keyframe_dt_s
    knots = np.concatenate([np.zeros((len(tokens), 1, 2)), plans[..., :2]], axis=1)       # origin + waypoints
    log_len = _path_length(knots[..., 0], knots[..., 1])
    v_start = np.array([float(gt[t].ego_velocity[0]) for t in tokens])
    v_end = np.hypot(*(knots[:, -1] - knots[:, -2]).T) / dt_k
    sim_len = _path_length(res.plan_states.x, res.plan_states.y)
    ref_len = _path_length(res.reference_states.x, res.reference_states.y)
    # the logged waypoints' own progress along the route (box centre, heading of the last chord)
    batch = SceneBatch.stack([scenes[t] for t in tokens])
    paths = Paths.from_batch(batch)
    c = settings.ego.rear_axle_to_center_m
    h_end = np.arctan2(*(knots[:, -1] - knots[:, -2]).T[::-1])
    end = knots[:, -1] + c * np.stack([np.cos(h_end), np.sin(h_end)], 1)
    start_c = np.repeat(np.array([[c, 0.0]]), len(tokens), 0)
    proj = paths.project(np.stack([start_c[:, 0], end[:, 0]], 1), np.stack([start_c[:, 1], end[:, 1]], 1))
    log_route_progress = np.maximum(proj[:, 1] - proj[:, 0], 0.0)
    # the same logged path scored without the tracker: does the log itself fail, or only its simulation?
    raw = untracked_states(plans, settings)
    m_raw = evaluate_trajectories(batch, raw.reshape(len(tokens), 1), replay_agents(batch, settings), settings,
                                  paths=paths)
    tracking_m = np.hypot(res.plan_states.x - raw.x, res.plan_states.y - raw.y).max(axis=1)
    rp = settings.reference
    n_f = len(rp.speed_limit_fractions)
    target = np.where(np.isfinite(batch.speed_limit), batch.speed_limit, rp.fallback_speed_mps)
    out = []
    for i, t in enumerate(tokens):
        r = rows[i]
        if not r["valid"]:
            continue
        choice = int(r["reference_proposal"])
        row = {"token": t, **{k: float(r[k]) for k in ("pdms",) + SUB_METRICS},
               "progress_m": float(r["progress_m"]), "reference_progress_m": float(r["reference_progress_m"]),
               "log_route_progress_m": float(log_route_progress[i]),
               "log_speed_mps": float(log_len[i] / horizon), "log_start_speed_mps": float(v_start[i]),
               "log_end_speed_mps": float(v_end[i]), "simulated_log_speed_mps": float(sim_len[i] / horizon),
               "reference_speed_mps": float(ref_len[i] / horizon),
               "reference_offset_m": float(rp.lateral_offsets_m[choice // n_f]),
               "reference_target_mps": float(target[i] * rp.speed_limit_fractions[choice % n_f]),
               "log_stops": bool(np.isfinite(batch.log_stop_xy[i]).all()),
               # the last keyframe (s) at rest before the log leaves its rest (the virtual stop's release), or None
               "log_stop_until_s": (float(batch.log_stop_until_s[i]) if np.isfinite(batch.log_stop_until_s[i])
                                    else None),
               "untracked_nc": float(m_raw.nc.value[i, 0]), "untracked_dac": float(m_raw.dac.value[i, 0]),
               "untracked_ttc": float(m_raw.ttc.value[i, 0]), "tracking_error_m": float(tracking_m[i]),
               "max_yaw_rate_radps": float(np.abs(res.plan_states.yaw_rate[i]).max()),
               "nc_step": int(r["nc_step"]), "dac_step": int(r["dac_step"]), "ttc_step": int(r["ttc_step"]),
               "comfort_step": int(r["comfort_step"])}
        row["cause"] = _cause(row, res, i, settings, threshold, tolerance)
        out.append(row)
    summary = {"samples": len(gt), "scored": len(out), "full_horizon": len(tokens),
               "means": {k: float(res.means[k]) for k in ("pdms",) + SUB_METRICS}}
    return summary, out


def _cause(row: dict, res, i: int, settings: PdmsSettings, threshold: float, tolerance: float) -> str | None:
    """The cause of a sample below ``threshold`` or with a sub-metric below 1 (module docstring), else None."""
    if row["pdms"] >= threshold and all(row[k] >= 1.0 for k in SUB_METRICS):
        return None
    for key, what in (("nc", "an at-fault contact"), ("dac", "a corner leaves the drivable area"),
                      ("ttc", "a projected contact within 0.9 s")):
        if row[key] < 1:
            who = "the logged path itself" if row["untracked_" + key] < 1 else "only the tracked log (not the log itself)"
            return f"{key.upper()} {row[key]:g}: {what}, {who}"
    if row["comfort"] < 1:
        return "C 0: " + ", ".join(_failing_comfort(res.plan_states, i, settings))
    if row["ep"] < 1:
        if row["log_speed_mps"] * settings.grid.horizon_s < row["reference_speed_mps"] * settings.grid.horizon_s - tolerance:
            if row["log_end_speed_mps"] >= row["log_start_speed_mps"] - 0.5:
                return "EP < 1: the log is slower than the reference and keeps or gains speed"
            return "EP < 1: the log is slower than the reference and slows down (not to rest)"
        if row["progress_m"] < row["log_route_progress_m"] - tolerance:
            return "EP < 1: the simulated log lags its own waypoints"
        return "EP < 1: the log is as fast but progresses less along the route"
    return f"PDMS < {threshold:g} with every sub-metric 1"


def table(summary: dict, rows: list[dict], settings: PdmsSettings) -> str:
    """The Markdown table of causes."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if r["cause"] is not None:
            groups[r["cause"]].append(r)
    m = summary["means"]
    lines = [f"{summary['scored']} samples scored ({summary['full_horizon']} with the whole 3 s ahead, of "
             f"{summary['samples']}); reference target {settings.reference.fallback_speed_mps:g} m/s. Means: "
             + ", ".join(f"{k.upper() if k != 'comfort' else 'C'} {v:.3f}" for k, v in m.items()), "",
             "| cause | samples | mean PDMS | mean EP | log speed (m/s) | reference speed (m/s) | log progress / "
             "reference progress (m) | tracking error (m) | turning |", "|---|---|---|---|---|---|---|---|---|"]
    ok = [r for r in rows if r["cause"] is None]
    for name, g in sorted(groups.items(), key=lambda kv: -len(kv[1])) + [("none (PDMS ≥ threshold, every "
                                                                           "sub-metric 1)", ok)]:
        if not g:
            continue
        mean = lambda k: float(np.mean([r[k] for r in g]))  # noqa: E731
        lines.append(f"| {name} | {len(g)} | {mean('pdms'):.3f} | {mean('ep'):.3f} | {mean('log_speed_mps'):.2f} | "
                     f"{mean('reference_speed_mps'):.2f} | {mean('progress_m'):.1f} / "
                     f"{mean('reference_progress_m'):.1f} | {mean('tracking_error_m'):.2f} | "
                     f"{np.mean([r['max_yaw_rate_radps'] > TURNING_RADPS for r in g]):.0%} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gt", type=Path, required=True, help="shards folder")
    ap.add_argument("--split", default="val")
    ap.add_argument("--threshold", type=float, default=0.95, help="PDMS below this is explained (default 0.95)")
    ap.add_argument("--tolerance", type=float, default=0.5, help="metres of path counted as equal (default 0.5)")
    ap.add_argument("--fallback-speed", type=float, default=None, help="reference target speed (m/s; default "
                    "NAVSIM's fallback, 15)")
    ap.add_argument("--logged-headings", action="store_true", help="give the plan the logged headings")
    ap.add_argument("--samples", type=Path, default=None, help="write the per-sample rows here (JSON lines)")
    args = ap.parse_args()
    settings = PdmsSettings()
    if args.fallback_speed is not None:
        settings = replace(settings, reference=replace(settings.reference, fallback_speed_mps=args.fallback_speed))
    t0 = time.perf_counter()
    summary, rows = analyse(args.gt, args.split, settings, args.threshold, args.tolerance, args.logged_headings)
    print(table(summary, rows, settings))
    explained = [r for r in rows if r["cause"] is not None]
    if explained:
        worst = sorted(explained, key=lambda r: r["pdms"])[:5]
        print("\nlowest PDMS: " + "; ".join(f"{r['token'][:8]} {r['pdms']:.3f} ({r['cause']}; log "
                                           f"{r['log_speed_mps']:.1f} vs reference {r['reference_speed_mps']:.1f} m/s)"
                                           for r in worst))
    if args.samples is not None:
        args.samples.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print(f"\n{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
