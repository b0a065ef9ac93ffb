"""Benchmark ``genad-data convert``: keyframes/s and peak memory.

(a) a trainval-sized synthetic set without images (850 scenes × 40 keyframes; target: under 5 minutes on
    2 cores with peak RSS under 6 GB), (b) a set with 1600×900 images (JPEG bytes copied, no re-encoding).

    python benchmarks/bench_convert.py --dataroot synth_trainval           # (a) on an existing synth set
    python benchmarks/bench_convert.py --images --scenes 10                 # (b) synthesises 10 scenes first

Without ``--dataroot`` the input set is synthesised first (that part is not timed).
"""
from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from genad_data.convert.pipeline import ConvertConfig, convert
from genad_data.synth.generate import SynthConfig, synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataroot", type=Path, default=None, help="an existing nuScenes-format set")
    parser.add_argument("--version", default="v1.0-trainval")
    parser.add_argument("--scenes", type=int, default=850, help="scenes to synthesise when no --dataroot")
    parser.add_argument("--images", action="store_true", help="(b): synthesise and convert 1600x900 images")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="genad-bench-convert-"))
    try:
        root = args.dataroot
        if root is None:
            root = tmp / "nuscenes"
            print(f"synthesising {args.scenes} scenes into {root} (not timed) ...")
            synthesize(SynthConfig(out_dir=root, version=args.version, num_scenes=args.scenes, write_images=args.images,
                                   image_width=1600, image_height=900, workers=args.workers), progress=True)
        t0 = time.perf_counter()
        summary = convert(ConvertConfig(dataroot=root, out_dir=tmp / "shards", version=args.version,
                                        workers=args.workers, include_images=args.images), progress=True)
        seconds = time.perf_counter() - t0
        rss_main = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        rss_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        size = sum(p.stat().st_size for p in (tmp / "shards").glob("*.parquet")) / 1e9
        print(f"keyframes {summary.rows} in {summary.shards} shards, skipped {summary.skipped}")
        print(f"wall time   {seconds:8.1f} s   {summary.rows / seconds:8.1f} keyframes/s   ({args.workers} workers,"
              f" images {'on' if args.images else 'off'})")
        print(f"peak RSS    main {rss_main:7.0f} MiB   largest worker {rss_child:7.0f} MiB   "
              f"(workers share the parent's tables by fork)")
        print(f"shards      {size:8.2f} GB")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
