"""Does GenAD learn on this data? Train ``tiny`` on a synthetic world and score the val split, with the paper's
ablations and the blind baselines beside it (a benchmark: it prints numbers, it is not a test).

    python benchmarks/learning.py --out learning_out                      # world + 4 runs + scores
    python benchmarks/learning.py --out learning_out --steps 600 --variants genad

Builds (once; reused when present) a v1.0-trainval-style synthetic world with at least 40 train and 10 val
scenes, converts it, trains GenAD-tiny and the ablations w/o E→A, w/o TPM, w/o LFTG for ``--steps`` each (same
seed, same batches), predicts the val split with the prior mean, and scores everything with the genad and vad
protocols next to constant velocity and the ego-MLP. With ``--holdout-scenes N`` (default 40) it also scores every
scored checkpoint and the baselines on a held-out world: N other drives through the same town (``genad-data synth
--simulation-offset``, all in one val split), where more of the situations occur that only ten val scenes may
miss (a queue behind a car stopped at a stop line, where constant velocity collides). ``--every-checkpoint``
scores GenAD at every checkpoint (every ``--ablation-steps`` steps), not only there and at the end. Writes
``OUT/learning.md`` (the tables, settings and times) and ``OUT/learning.json``.
"""
from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

VARIANTS = {"genad": (), "no-e2a": ("no-e2a",), "no-tpm": ("no-tpm",), "no-lftg": ("no-lftg",)}
NAMES = {"genad": "GenAD-tiny", "no-e2a": "GenAD-tiny w/o E→A", "no-tpm": "GenAD-tiny w/o TPM",
         "no-lftg": "GenAD-tiny w/o LFTG"}


def cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def synth_and_convert(root: Path, scenes: int, keyframes: int, image_size: str, workers: int,
                      simulation_offset: int = 0, all_val: bool = False) -> Path:
    """A v1.0-trainval synthetic world in ``root/nuscenes`` converted to ``root/shards`` (reused when present); with
    ``all_val`` every scene goes to the val split. Returns the shards folder."""
    from genad_data.convert.pipeline import ConvertConfig, convert
    from genad_data.nuscenes.splits import splits_document
    from genad_data.synth.generate import SynthConfig, scene_names, synthesize

    shards = root / "shards"
    if (shards / "manifest.json").exists():
        return shards
    w, h = (int(v) for v in image_size.split("x"))
    t0 = time.perf_counter()
    summary = synthesize(SynthConfig(out_dir=root / "nuscenes", version="v1.0-trainval", num_scenes=scenes,
                                     keyframes_per_scene=keyframes, image_width=w, image_height=h, workers=workers,
                                     simulation_offset=simulation_offset))
    splits_file = None
    if all_val:
        splits_file = root / "splits-all-val.json"
        names = sorted(n for ns in scene_names("v1.0-trainval", scenes).values() for n in ns)
        splits_file.write_text(json.dumps(splits_document({"val": names}), indent=1))
    convert(ConvertConfig(dataroot=root / "nuscenes", out_dir=shards, version="v1.0-trainval", workers=workers,
                          splits_file=splits_file), progress=False)
    print(f"{root}: {scenes} scenes (drives {simulation_offset}…{simulation_offset + scenes - 1}), "
          f"{summary.counts['sample']} keyframes in {time.perf_counter() - t0:.0f} s")
    return shards


def build_world(out: Path, train_scenes: int, val_scenes: int, keyframes: int, image_size: str, workers: int) -> Path:
    """``out/shards``: the fewest v1.0-trainval scenes with at least ``train_scenes`` train and ``val_scenes`` val."""
    from genad_data.synth.generate import scene_names

    n = train_scenes + val_scenes
    while True:
        split = scene_names("v1.0-trainval", n)
        if len(split["train"]) >= train_scenes and len(split["val"]) >= val_scenes:
            break
        n += 1
    return synth_and_convert(out, n, keyframes, image_size, workers)


def build_holdout(out: Path, shards: Path, scenes: int, keyframes: int, image_size: str, workers: int) -> Path:
    """``out/holdout/shards``: ``scenes`` drives through the town of the world ``shards`` was converted from that it
    does not hold (simulation offset = its scene count), every scene in the val split."""
    from genad_data.shards.reader import Shards

    offset = Shards.open(shards).manifest["source"]["tables"]["scene"]
    return synth_and_convert(out / "holdout", scenes, keyframes, image_size, workers, offset, all_val=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("learning_out"))
    parser.add_argument("--train-scenes", type=int, default=40)
    parser.add_argument("--val-scenes", type=int, default=10)
    parser.add_argument("--keyframes", type=int, default=20)
    parser.add_argument("--image-size", default="320x180")
    parser.add_argument("--steps", type=int, default=1000, help="optimiser steps of GenAD (the schedule's length)")
    parser.add_argument("--ablation-steps", type=int, default=500,
                        help="the ablations stop here, on the same schedule; GenAD is also scored at this step")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--workers", type=int, default=1, help="data-loader processes")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every-checkpoint", action="store_true",
                        help="score GenAD at every checkpoint (every --ablation-steps steps), not only there and at "
                             "the end: the learning curve")
    parser.add_argument("--holdout-scenes", type=int, default=40,
                        help="scenes of the held-out world every checkpoint is also scored on (0: none)")
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="a model or train.* setting for every run (repeatable), e.g. geometry.image_hw=192,320")
    args = parser.parse_args()

    from cli.model import build_configs
    from genad_eval.baselines import write_baseline
    from genad_eval.report import comparison_table
    from genad_eval.score import score_file
    from genad_model.ego_mlp import write_ego_mlp
    from genad_model.training.loop import RunSpec, prediction_meta, train
    from genad_model.training.predict import PredictSettings, load_model, predict_to_file

    shards = build_world(args.out, args.train_scenes, args.val_scenes, args.keyframes, args.image_size, 2)
    holdout = None
    if args.holdout_scenes > 0:
        holdout = build_holdout(args.out, shards, args.holdout_scenes, args.keyframes, args.image_size, 2)
    protocols = ["genad", "vad"]
    reports, held_out, timing = {}, {}, {}
    for name in args.variants:
        run = args.out / f"run-{name}"
        stop = args.steps if name == "genad" else args.ablation_steps
        model_cfg, train_cfg = build_configs("tiny", args.settings, VARIANTS[name],
                                             {"steps": args.steps, "batch_size": args.batch_size,
                                              "workers": args.workers, "seed": args.seed,
                                              "ckpt_every": args.ablation_steps}, None)
        t0, c0 = time.perf_counter(), cpu_seconds()
        result = train(RunSpec(shards=shards, out=run, model=model_cfg, train=train_cfg,
                               resume=(run / "last.pt").exists(), stop_after=stop))
        # the times of this invocation: steps trained by an earlier one (a resumed run) are not in them
        seconds = {"wall_s": time.perf_counter() - t0, "cpu_s": cpu_seconds() - c0, "steps": stop,
                   "trained_here": result.step - result.start_step}
        checkpoints = [(stop, run / "last.pt")]
        if name == "genad":
            earlier = range(args.ablation_steps, stop, args.ablation_steps)
            checkpoints[:0] = [(step, run / "checkpoints" / f"step-{step}.pt")
                               for step in (earlier if args.every_checkpoint else earlier[:1])]
        for step, ckpt_path in checkpoints:
            label = f"{NAMES[name]} @ {step} steps"
            model, ckpt = load_model(ckpt_path)
            path = args.out / f"predictions-{name}-{step}.json"
            predict_to_file(model, shards, path, PredictSettings(split="val"),
                            prediction_meta(model.config, shards, int(ckpt["step"]), str(ckpt_path), "mean"))
            reports[label] = score_file(path, shards, "val", protocols)
            if holdout is not None:
                path = args.out / f"holdout-{name}-{step}.json"
                predict_to_file(model, holdout, path, PredictSettings(split="val"),
                                prediction_meta(model.config, holdout, int(ckpt["step"]), str(ckpt_path), "mean"))
                held_out[label] = score_file(path, holdout, "val", protocols)
        timing[NAMES[name]] = seconds
        print(f"{NAMES[name]}: {seconds['trained_here']} steps trained here, {seconds['wall_s']:.0f} s wall, "
              f"{seconds['cpu_s']:.0f} CPU-s")
    for label, name in (("constant velocity", "constant-velocity"), ("ego-MLP", "ego-mlp")):
        for target, prefix, into in ((shards, "predictions", reports), (holdout, "holdout", held_out)):
            if target is None:
                continue
            path = args.out / f"{prefix}-{name}.json"
            if name == "ego-mlp":                        # fitted on the training world's train split
                write_ego_mlp(target, path, seed=args.seed, train_shards_path=shards)
            else:
                write_baseline(name, target, path)
            into[label] = score_file(path, target, "val", protocols)
    table = comparison_table(reports, protocols)
    settings = (f"tiny, GenAD {args.steps} steps, ablations {args.ablation_steps} steps of the same schedule, "
                f"global batch {args.batch_size}, seed {args.seed}, world "
                f"{args.train_scenes}+ train / {args.val_scenes}+ val scenes × {args.keyframes} keyframes at "
                f"{args.image_size}" + (f", settings {' '.join(args.settings)}" if args.settings else ""))
    lines = ["# Learning benchmark", "", settings, "", table, "",
             "| run | steps | trained by this run | wall s | CPU s |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {v['steps']} | {v['trained_here']} | {v['wall_s']:.0f} | {v['cpu_s']:.0f} |"
              for k, v in timing.items()]
    if held_out:
        lines += ["", f"## Held-out world: {args.holdout_scenes} other drives through the same town (val split of "
                  "`holdout/shards`)", "", comparison_table(held_out, protocols)]
    (args.out / "learning.md").write_text("\n".join(lines) + "\n")
    (args.out / "learning.json").write_text(json.dumps({"settings": vars(args) | {"out": str(args.out)},
                                                        "timing": timing,
                                                        "reports": {k: _plain(v) for k, v in reports.items()},
                                                        "holdout": {k: _plain(v) for k, v in held_out.items()}},
                                                       indent=1, default=str))
    print("\n".join(lines))


def _plain(report: dict) -> dict:
    """The report without PR curves (arrays)."""
    out = {}
    for k, v in report.items():
        if isinstance(v, dict):
            out[k] = _plain(v)
        elif k != "_pr_curves":
            out[k] = v
    return {k: v for k, v in out.items() if k != "_pr_curves"}


if __name__ == "__main__":
    main()
