"""Benchmark ``genad-data synth``: wall time, throughput and peak memory of writing a synthetic set.

The default is the trainval-sized run the foundation issue asks for (850 scenes × 40 keyframes, no
images, 2 workers; about half an hour on 2 cores). Smaller runs for a quick look::

    python benchmarks/bench_synth.py                      # 850 scenes, v1.0-trainval, no images
    python benchmarks/bench_synth.py --scenes 20 --images # with 640x360 camera images
    python benchmarks/bench_synth.py --sweeps --out DIR   # with the non-keyframe sweeps: nuScenes' table sizes

It prints the row count and JSON size of every table.
"""
from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from genad_data.synth.generate import SynthConfig, synthesize


def _du_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=850)
    parser.add_argument("--keyframes-per-scene", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--images", action="store_true", help="render camera images (640x360)")
    parser.add_argument("--sweeps", action="store_true", help="write the sweeps' records too (synth --sweeps)")
    parser.add_argument("--sweep-blobs", action="store_true", help="and their files (synth --sweep-blobs)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one, removed)")
    args = parser.parse_args()

    out = args.out or Path(tempfile.mkdtemp(prefix="genad-bench-synth-"))
    cfg = SynthConfig(out_dir=out, version="v1.0-trainval", num_scenes=args.scenes,
                      keyframes_per_scene=args.keyframes_per_scene, write_images=args.images, workers=args.workers,
                      sweeps=args.sweeps or args.sweep_blobs, sweep_blobs=args.sweep_blobs)
    t0 = time.perf_counter()
    summary = synthesize(cfg, progress=True)
    seconds = time.perf_counter() - t0
    rss_main = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    size_gb = _du_bytes(out) / 1e9
    c = summary.counts
    print(f"scenes {c['scene']}  samples {c['sample']}  annotations {c['sample_annotation']}  "
          f"instances {c['instance']}  sample_data {c['sample_data']}  ego_pose {c['ego_pose']}"
          f"{'  (with sweeps)' if cfg.sweeps else ''}")
    for table, rows in c.items():
        print(f"  {table:18s} {rows:10,d} rows  {(out / cfg.version / f'{table}.json').stat().st_size / 1e6:10.1f} MB")
    print(f"wall time      {seconds:8.1f} s   ({c['sample'] / seconds:.1f} keyframes/s, {seconds / c['scene']:.2f} s/scene,"
          f" {args.workers} workers)")
    print(f"peak RSS       main {rss_main:7.0f} MiB   largest worker {rss_child:7.0f} MiB")
    print(f"written        {size_gb:8.2f} GB in {out}")
    if args.out is None:
        shutil.rmtree(out)


if __name__ == "__main__":
    main()
