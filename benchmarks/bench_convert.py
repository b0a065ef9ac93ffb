"""Benchmark ``genad-data convert``: time per phase, keyframes/s and peak memory per process.

(a) a trainval-sized synthetic set with sweeps and without images (``genad-data synth --version v1.0-trainval
    --scenes 850 --sweeps --no-images``: nuScenes' table sizes, ~2.6 M sample_data and ego_pose records; goal:
    ≤ 90 s and ≤ 3 GB peak RSS in any process with ``--workers 2`` on 2 cores), (b) a set with 1600×900 images
    (JPEG bytes copied, no re-encoding).

    python benchmarks/bench_convert.py --dataroot synth_trainval_sweeps     # (a) on an existing synth set
    python benchmarks/bench_convert.py --images --scenes 10                 # (b) synthesises 10 scenes first

Without ``--dataroot`` the input set is synthesised first (that part is not timed). Phases: tables (load and
check every table), index (scenes, splits, shard plan), shards (converting and writing, wall), with the CPU
seconds of building rows and of writing summed over the worker processes.
"""
from __future__ import annotations

import argparse
import json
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
        manifest = json.loads((tmp / "shards" / "manifest.json").read_text())
        tables = manifest["source"]["tables"]
        print("tables      " + ", ".join(f"{tables[t]:,} {t}" for t in ("sample", "sample_data", "ego_pose",
                                                                          "sample_annotation", "instance")))
        print(f"keyframes {summary.rows} in {summary.shards} shards, skipped {summary.skipped}")
        p = summary.phases
        print(f"phases      tables {p['tables']:6.1f} s   index {p['index']:5.1f} s   shards {p['shards']:6.1f} s   "
              f"(CPU: rows {p.get('scenes_cpu', 0.0):6.1f} s, writing {p.get('writing_cpu', 0.0):5.1f} s)")
        print(f"memory      main after the tables {p.get('tables_peak_rss_mib') or 0:7.0f} MiB")
        print(f"wall time   {seconds:8.1f} s   {summary.rows / seconds:8.1f} keyframes/s   ({args.workers} workers,"
              f" images {'on' if args.images else 'off'})")
        print(f"peak RSS    main {rss_main:7.0f} MiB   largest child {rss_child:7.0f} MiB   "
              f"(children: the annotation loader and the workers; fork shares the parent's tables)")
        print(f"shards      {size:8.2f} GB")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
