"""The training loop end to end on the tiny shards: resume equality, the run folder, clear errors, and a
checkpoint turned into predictions that the evaluator accepts."""
from __future__ import annotations

import csv
import dataclasses
import json

import pytest
import torch
from click.testing import CliRunner

from cli.model import main as model_cli
from genad_model.config import preset
from genad_model.training.checkpoint import load_checkpoint, save_checkpoint
from genad_model.training.config import tiny_train
from genad_model.training.loop import RunSpec, TrainingError, train

STEPS = 4


def _spec(shards, out, **train_changes):
    tcfg = tiny_train().replace(steps=STEPS, batch_size=2, workers=0, threads=1, ckpt_every=2, **train_changes)
    return RunSpec(shards=shards, out=out, model=preset("tiny"), train=tcfg, progress=False)


@pytest.fixture(scope="module")
def uninterrupted(tiny_shards, tmp_path_factory):
    out = tmp_path_factory.mktemp("run_full")
    # validation at the last step: it must not disturb training (the resumed run below does not validate)
    result = train(_spec(tiny_shards, out, val_every=STEPS))
    return out, result


def test_a_run_stopped_and_resumed_equals_an_uninterrupted_run_bit_for_bit(tiny_shards, tmp_path, uninterrupted):
    full_dir, full = uninterrupted
    assert full.step == STEPS and full.start_step == 0 and not full.stopped_early
    half = train(dataclasses.replace(_spec(tiny_shards, tmp_path), stop_after=STEPS // 2))
    assert not (tmp_path / "val").exists()
    assert half.step == STEPS // 2 and half.stopped_early
    resumed = train(dataclasses.replace(_spec(tiny_shards, tmp_path), resume=True))
    # (the full run validated at its last step; the resumed one did not: training is unaffected)
    assert resumed.step == STEPS and resumed.start_step == STEPS // 2
    a = load_checkpoint(full_dir / "last.pt")["model"]
    b = load_checkpoint(tmp_path / "last.pt")["model"]
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:5]
    # the resumed CSV has every step once, with the same losses as the uninterrupted run
    rows_full = list(csv.DictReader((full_dir / "train.csv").open()))
    rows_resumed = list(csv.DictReader((tmp_path / "train.csv").open()))
    assert [r["step"] for r in rows_resumed] == [str(s) for s in range(1, STEPS + 1)]
    assert [r["loss"] for r in rows_resumed] == [r["loss"] for r in rows_full]


def test_the_run_folder_holds_config_csv_and_loadable_checkpoints(uninterrupted):
    out, _ = uninterrupted
    config = json.loads((out / "config.json").read_text())
    assert config["model"]["name"] == "tiny" and config["train"]["batch_size"] == 2
    assert len(config["shards"]["manifest_sha256"]) == 64 and config["shards"]["schema_version"] >= 1
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step-2.pt", "step-4.pt"]
    ckpt = torch.load(out / "checkpoints" / "step-2.pt", weights_only=True)
    assert {"model", "optimizer", "scheduler", "config", "train", "step", "rng", "sampler"} <= set(ckpt)
    assert ckpt["step"] == 2 and ckpt["config"] == preset("tiny").to_dict()
    rows = list(csv.DictReader((out / "train.csv").open()))
    assert len(rows) == STEPS
    for column in ("lr", "lr_backbone", "loss", "grad_norm", "samples_per_s", "data_wait", "kl", "plan.reg",
                   "det.cls", "map.cls", "motion.reg"):
        assert column in rows[0], column
    terms = [k for k in rows[0] if k.split(".")[0] in ("det", "map", "motion", "plan") or k == "kl"]
    for r in rows:                     # the total is the sum of the logged terms (to the CSV's 6 digits)
        assert float(r["loss"]) == pytest.approx(sum(float(r[k]) for k in terms), rel=1e-4)
    # the last step was validated in-process: its metrics are in the CSV and in val/step-4/
    assert rows[-1]["val_l2_3s"] != "" and float(rows[-1]["val_l2_3s"]) > 0
    assert all(r["val_l2_3s"] == "" for r in rows[:-1])
    metrics = json.loads((out / "val" / f"step-{STEPS}" / "metrics.json").read_text())
    assert float(rows[-1]["val_l2_3s"]) == pytest.approx(metrics["genad"]["planning"]["l2_at_3s"], rel=1e-5)
    assert float(rows[-1]["val_map_mAP"]) == pytest.approx(metrics["genad"]["map"]["map.mean"], rel=1e-5, abs=1e-9)
    # warm-up: lr rises from lr/3 over the first 20 iterations
    assert float(rows[0]["lr"]) == pytest.approx(1e-3 / 3, rel=1e-4)
    assert float(rows[1]["lr"]) == pytest.approx(1e-3 * (1 - (1 - 1 / 20) * 2 / 3), rel=1e-4)


def test_predict_writes_what_the_evaluator_scores_without_gt(tiny_shards, uninterrupted, tmp_path):
    from genad_data.shards.reader import Shards
    from genad_eval.score import score_file

    out, _ = uninterrupted
    path = tmp_path / "predictions.json"
    result = CliRunner().invoke(model_cli, ["predict", str(out / "last.pt"), str(tiny_shards), "--out", str(path),
                                            "--no-progress"])
    assert result.exit_code == 0, result.output
    doc = json.loads(path.read_text())
    meta = doc["meta"]
    assert meta["method"] == "GenAD-tiny" and meta["step"] == STEPS and meta["uses_ego_status"] is False
    assert meta["uses_gt_command"] is True and meta["latent"] == "mean" and meta["not_genad"] == []
    assert meta["shards"]["manifest_sha256"] == Shards.open(tiny_shards).manifest_sha256()
    val_tokens = Shards.open(tiny_shards).read(columns=["sample_token"], split="val").column("sample_token")
    assert set(doc["results"]) == set(val_tokens.to_pylist())
    sample = next(iter(doc["results"].values()))
    assert len(sample["plan"]) == 6 and len(sample["agents"]) == 100 and len(sample["map"]) == 50
    assert len(sample["agents"][0]["trajectories"]) == 6
    crossing = [m for m in sample["map"] if m["label"] == "ped_crossing"]
    assert all(m["points"][0] == m["points"][-1] for m in crossing)       # rings are closed again
    report = score_file(path, None, protocols=["genad"])
    assert report["meta"]["samples"] == len(val_tokens)
    assert {"planning", "motion", "map", "detection"} <= set(report["genad"])


def test_recurrent_prediction_equals_the_window_forward_for_the_third_keyframe(tiny_shards, uninterrupted):
    """predict caches each keyframe's BEV: the network output for keyframe t must equal a forward over the
    window (t-2, t-1, t) in eval mode, where the first frame of the window has no previous BEV — that holds
    for t = 1 (a two-frame window from the scene's start)."""
    from genad_data.shards.reader import Shards
    from genad_model.training.data import DataConfig, ShardDataset, collate
    from genad_model.training.predict import load_model, scene_sequences

    out, _ = uninterrupted
    model, _ = load_model(out / "last.pt")
    seq = scene_sequences(Shards.open(tiny_shards), "val")[0]
    cfg = model.config
    single = ShardDataset(tiny_shards, "val", DataConfig.from_model(cfg.replace(history_frames=0), train=False))
    window = ShardDataset(tiny_shards, "val", DataConfig.from_model(cfg.replace(history_frames=1), train=False))
    pos = {t: i for i, t in enumerate(single.index.tokens)}
    with torch.no_grad():
        first = model(collate([single[pos[seq[0]["token"]]]]).to_batch("cpu"))
        b1 = collate([single[pos[seq[1]["token"]]]]).to_batch("cpu")
        b1 = dataclasses.replace(b1, prev_valid=torch.tensor([[True]]),
                                 ego_motion=torch.tensor(seq[1]["motion"], dtype=b1.ego_motion.dtype)[None, None])
        recurrent = model(b1, prev_bev=first.bev)
        windowed = model(collate([window[pos[seq[1]["token"]]]]).to_batch("cpu"))
    assert torch.allclose(recurrent.bev, windowed.bev, atol=1e-4)
    assert torch.allclose(recurrent.plan_xy, windowed.plan_xy, atol=1e-4)


# ------------------------------------------------------------------------------------------------ errors

def _train_cli(*args):
    return CliRunner().invoke(model_cli, ["train", *map(str, args), "--no-progress", "--workers", "0"])


def _one_line_error(result, *fragments):
    assert result.exit_code != 0
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    text = result.output.strip().splitlines()[-1]
    for f in fragments:
        assert f in text, text


def test_unknown_set_key_is_a_one_line_error(tiny_shards, tmp_path):
    _one_line_error(_train_cli(tiny_shards, "--out", tmp_path / "r", "--set", "bev.layerz=3"), "bev.layerz")
    _one_line_error(_train_cli(tiny_shards, "--out", tmp_path / "r", "--set", "train.lr=fast"), "train.lr")
    assert not (tmp_path / "r" / "last.pt").exists()


def test_an_empty_split_and_shards_without_images_are_refused(tiny_shards, tmp_path):
    from genad_data.convert.pipeline import ConvertConfig, convert

    world = tiny_shards.parent / "nuscenes"
    val_only = tmp_path / "val_only"
    convert(ConvertConfig(dataroot=world, out_dir=val_only, version="v1.0-trainval", split="val"), progress=False)
    _one_line_error(_train_cli(val_only, "--out", tmp_path / "r1", "--steps", 1), "'train' split has no keyframes")
    no_images = tmp_path / "no_images"
    convert(ConvertConfig(dataroot=world, out_dir=no_images, version="v1.0-trainval", include_images=False),
            progress=False)
    _one_line_error(_train_cli(no_images, "--out", tmp_path / "r2", "--steps", 1, "--batch-size", 1), "images")
    _one_line_error(_train_cli(tmp_path / "nowhere", "--out", tmp_path / "r3"), "nowhere", "not a folder")


def test_a_range_beyond_the_shards_map_and_a_bad_batch_are_refused(tiny_shards, tmp_path):
    _one_line_error(_train_cli(tiny_shards, "--out", tmp_path / "r", "--set", "geometry.x_range_m=-50,50"),
                    "does not fit the shards")
    _one_line_error(_train_cli(tiny_shards, "--out", tmp_path / "r", "--resume"), "config.json")


def test_a_non_finite_loss_stops_with_the_breakdown_and_the_tokens(tiny_shards, tmp_path):
    result = _train_cli(tiny_shards, "--out", tmp_path / "r", "--steps", 2, "--batch-size", 2,
                        "--set", "loss.det_cls=nan")
    _one_line_error(result, "non-finite loss at step 1", "det.cls=nan", "samples")
    report = json.loads((tmp_path / "r" / "nonfinite.json").read_text())
    assert report["step"] == 1 and len(report["sample_tokens"]) == 2
    assert not (tmp_path / "r" / "last.pt").exists()


def test_train_csv_resumes_at_the_checkpoint_and_drops_a_torn_row(tmp_path):
    from genad_model.training.loop import _CsvLog

    path = tmp_path / "train.csv"
    log = _CsvLog(path, 0)
    for step in (1, 2, 3):
        log.write({"step": step, "loss": 1.0 / step})
    log.close()
    with path.open("a") as fh:
        fh.write("4,0.2")                       # a row cut short by a kill
    log = _CsvLog(path, 2)                      # the checkpoint is at step 2
    log.write({"step": 3, "loss": 0.5})
    log.close()
    rows = list(csv.reader(path.open()))
    assert rows[0][:2] == ["step", "loss"]
    assert [r[:2] for r in rows[1:]] == [["1", "1"], ["2", "0.5"], ["3", "0.5"]]


def test_resume_accepts_a_checkpoint_written_before_a_config_field_existed(tiny_shards, tmp_path, uninterrupted):
    # a field added later (here detection.query_init) compares at its default; a real difference still refuses
    full_dir, _ = uninterrupted
    (tmp_path / "run").mkdir()
    ckpt = load_checkpoint(full_dir / "last.pt")
    del ckpt["config"]["detection"]["query_init"]
    save_checkpoint(tmp_path / "run" / "last.pt", ckpt)
    spec = dataclasses.replace(_spec(tiny_shards, tmp_path / "run"), resume=True)
    assert train(spec).step == STEPS
    ckpt["config"]["loss"]["kl"] = 2.0
    save_checkpoint(tmp_path / "run" / "last.pt", ckpt)
    with pytest.raises(TrainingError, match="model settings differ"):
        train(spec)


def test_out_of_range_options_are_refused_before_anything_is_written(tiny_shards, tmp_path):
    out = tmp_path / "r"
    for option, value in (("--steps", 0), ("--epochs", 0), ("--batch-size", 0), ("--threads", 0),
                          ("--workers", -1), ("--ckpt-every", 0), ("--lr", 0), ("--val-scenes", 0)):
        result = CliRunner().invoke(model_cli, ["train", str(tiny_shards), "--out", str(out), option, str(value)])
        assert result.exit_code == 2 and option in result.output, (option, result.output)
    _one_line_error(_train_cli(tiny_shards, "--out", out, "--set", "train.steps=0"), "train.steps", ">= 1")
    _one_line_error(_train_cli(tiny_shards, "--out", out, "--set", "train.gridmask_p=1.5"), "train.gridmask_p")
    assert not out.exists()


def test_validation_without_val_keyframes_and_resuming_on_other_shards_are_refused(tiny_shards, uninterrupted,
                                                                                     tmp_path):
    import shutil

    from genad_data.convert.pipeline import ConvertConfig, convert

    train_only = tmp_path / "train_only"
    convert(ConvertConfig(dataroot=tiny_shards.parent / "nuscenes", out_dir=train_only, version="v1.0-trainval",
                          split="train"), progress=False)
    _one_line_error(_train_cli(train_only, "--out", tmp_path / "r", "--steps", 2, "--val-every", 1),
                    "--val-every 1", "'val' split")
    assert not (tmp_path / "r" / "last.pt").exists()
    full_dir, _ = uninterrupted                          # trained on tiny_shards, whose manifest differs
    shutil.copytree(full_dir, tmp_path / "copy", ignore=shutil.ignore_patterns("val", "checkpoints"))
    _one_line_error(_train_cli(train_only, "--out", tmp_path / "copy", "--resume", "--steps", STEPS + 2,
                                "--val-every", 0),
                    "trained on other shards")
    assert load_checkpoint(tmp_path / "copy" / "last.pt")["step"] == STEPS


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal where CUDA is missing")
def test_cuda_where_there_is_none_is_a_one_line_error(tiny_shards, uninterrupted, tmp_path):
    out, _ = uninterrupted
    _one_line_error(_train_cli(tiny_shards, "--out", tmp_path / "r", "--device", "cuda"), "--device cuda")
    result = CliRunner().invoke(model_cli, ["predict", str(out / "last.pt"), str(tiny_shards), "--out",
                                            str(tmp_path / "p.json"), "--device", "cuda", "--no-progress"])
    _one_line_error(result, "--device cuda")
    _one_line_error(CliRunner().invoke(model_cli, ["benchmark", "--device", "cuda"]), "--device cuda")
    assert not (tmp_path / "p.json").exists()


def test_predict_refuses_an_empty_split_and_a_file_that_is_not_a_checkpoint(tiny_shards, uninterrupted, tmp_path):
    out, _ = uninterrupted
    path = tmp_path / "p.json"

    def predict(checkpoint, *more):
        return CliRunner().invoke(model_cli, ["predict", str(checkpoint), str(tiny_shards), "--out", str(path),
                                              "--no-progress", *more])

    # tiny_shards has 3 train scenes × 8 keyframes and 1 val scene, no test scene
    _one_line_error(predict(out / "last.pt", "--split", "test"), "'test' split has no keyframes", "train 24, val 8")
    text_file = tmp_path / "notes.pt"
    text_file.write_text("not a checkpoint\n")
    _one_line_error(predict(text_file), "notes.pt", "not a checkpoint")
    _one_line_error(predict(tmp_path / "missing.pt"), "missing.pt", "no such checkpoint")
    result = predict(out / "last.pt", "--samples", "0")
    assert result.exit_code == 2 and "--samples" in result.output
    assert not path.exists()


def test_benchmark_refuses_shards_it_cannot_read_before_measuring(tmp_path):
    result = CliRunner().invoke(model_cli, ["benchmark", "--shards", str(tmp_path / "nowhere"), "--steps", "1"])
    _one_line_error(result, "nowhere", "not a folder")
    assert "samples/s" not in result.output
