"""Scoring end to end on a converted synthetic set: oracle identity, baselines, the CLI and its reports."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.eval import main as genad_eval
from genad_data.convert.pipeline import ConvertConfig, convert
from genad_data.synth.generate import SynthConfig, synthesize
from genad_eval import baselines
from genad_eval.ground_truth import load_ground_truth

VERSION = "v1.0-trainval"


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    root = tmp_path_factory.mktemp("nuscenes")
    synthesize(SynthConfig(out_dir=root, version=VERSION, num_scenes=6, keyframes_per_scene=14, write_images=False,
                           seed=5), progress=False)
    out = tmp_path_factory.mktemp("shards")
    convert(ConvertConfig(dataroot=root, out_dir=out, version=VERSION, include_images=False), progress=False)
    return out


def _score(runner, shards, predictions, tmp_path, *extra):
    metrics = tmp_path / "metrics.json"
    result = runner.invoke(genad_eval, ["score", str(predictions), "--gt", str(shards), "--split", "all",
                                        "--protocol", "all", "--json", str(metrics), *extra])
    assert result.exit_code == 0, result.output
    return json.loads(metrics.read_text()), result.output


@pytest.mark.parametrize("frame", ["ego", "lidar"])
def test_oracle_scores_are_perfect_where_no_protocol_quirk_prevents_it(shards, tmp_path, frame):
    runner = CliRunner()
    preds = tmp_path / "oracle.json"
    assert runner.invoke(genad_eval, ["baseline", "oracle", "--gt", str(shards), "--out", str(preds), "--split", "all",
                                      "--frame", frame]).exit_code == 0
    m, out = _score(runner, shards, preds, tmp_path)
    assert m["meta"]["samples"] == 84 and m["meta"]["frame"] == frame and m["meta"]["not_submitted"] == []
    for name in ("genad", "vad", "uniad", "bevplanner", "strict"):
        plan = m[name]["planning"]
        for h in ("1s", "2s", "3s", "avg"):
            assert plan[f"l2_at_{h}"] == pytest.approx(0.0, abs=1e-9)
            assert plan[f"l2_upto_{h}"] == pytest.approx(0.0, abs=1e-9)
            assert plan[f"collision_at_{h}"] == 0.0 and plan[f"collision_any_{h}"] == 0.0
        assert m[name]["map"]["map.mean"] == pytest.approx(1.0)
        det = m[name]["detection"]
        present = [c for c, n in det["counts"]["gt"].items() if n > 0]
        assert present and all(det["ap"][c][t] == pytest.approx(1.0) for c in present for t in det["ap"][c]
                               if name in ("uniad", "bevplanner", "strict"))
    # Samples scored: VAD-style protocols only score samples with the whole 3 s future; UniAD scores every one.
    assert m["vad"]["planning"]["samples"] == 6 * (14 - 6) and m["uniad"]["planning"]["samples"] == 84
    # Our protocol's motion has no window quirk: EPA 1 and zero errors.
    for bucket in ("car", "pedestrian"):
        strict = m["strict"]["motion"][bucket]
        assert strict["epa"] == pytest.approx(1.0) and strict["min_ade"] == pytest.approx(0.0, abs=1e-9)
    assert "Planning (L2 in m, collision in %)" in out


def test_baselines_rank_as_expected(shards, tmp_path):
    gt = load_ground_truth(shards, "all")
    runner = CliRunner()
    l2 = {}
    for name in ("stationary", "constant-velocity", "ego-mlp"):
        path = tmp_path / f"{name}.json"
        result = runner.invoke(genad_eval, ["baseline", name, "--gt", str(shards), "--out", str(path), "--split", "all"])
        assert result.exit_code == 0, result.output
        m, _ = _score(runner, shards, path, tmp_path)
        l2[name] = m["vad"]["planning"]["l2_upto_avg"]
        assert m["meta"]["not_submitted"] == ["agents", "map"] and "motion" not in m["vad"]
    # Standing still is worse than keeping the current velocity (the egos mostly drive).
    assert l2["constant-velocity"] < l2["stationary"]
    assert all(math.isfinite(v) for v in l2.values())
    # The constant-velocity plan is what it says: 0.5 k s of the current ego velocity.
    doc = baselines.constant_velocity(gt)
    token = next(iter(gt))
    np.testing.assert_allclose(doc["results"][token]["plan"][5], 3.0 * gt[token].ego_velocity)


def test_score_cli_errors_and_partial(shards, tmp_path):
    runner = CliRunner()
    preds = tmp_path / "cv.json"
    runner.invoke(genad_eval, ["baseline", "constant-velocity", "--gt", str(shards), "--out", str(preds), "--split", "all"])
    doc = json.loads(preds.read_text())
    dropped = sorted(doc["results"])[0]
    del doc["results"][dropped]
    preds.write_text(json.dumps(doc))
    result = runner.invoke(genad_eval, ["score", str(preds), "--gt", str(shards), "--split", "all"])
    assert result.exit_code == 2 and f"results['{dropped}']: missing" in result.output
    m, out = _score(runner, shards, preds, tmp_path, "--allow-partial", "--markdown", str(tmp_path / "r.md"),
                    "--plots", str(tmp_path / "plots"))
    assert m["meta"]["missing"] == 1 and m["meta"]["samples"] == 83
    assert (tmp_path / "r.md").read_text().startswith("# Scores: constant-velocity")
    assert (tmp_path / "plots" / "planning_per_horizon.png").read_bytes()[:4] == b"\x89PNG"
    (tmp_path / "bad.json").write_text("[1, 2")
    bad = runner.invoke(genad_eval, ["score", str(tmp_path / "bad.json"), "--gt", str(shards)])
    assert bad.exit_code == 2 and "not a JSON file" in bad.output


def _metrics_without_timings(m: dict) -> dict:
    return {k: v for k, v in m.items() if k != "meta"} | {"meta": {k: v for k, v in m["meta"].items() if k != "seconds"}}


def test_score_without_gt_uses_the_shards_named_in_meta(shards, tmp_path, monkeypatch):
    import hashlib

    from genad_eval.prediction_writer import write_predictions

    runner = CliRunner()
    preds = tmp_path / "cv.json"
    assert runner.invoke(genad_eval, ["baseline", "constant-velocity", "--gt", str(shards), "--out", str(preds),
                                      "--split", "all"]).exit_code == 0
    doc = json.loads(preds.read_text())
    digest = hashlib.sha256((shards / "manifest.json").read_bytes()).hexdigest()
    assert doc["meta"]["shards"] == {"path": str(shards), "manifest_sha256": digest}
    with_gt, _ = _score(runner, shards, preds, tmp_path)

    def score_without_gt(path, *extra):
        metrics = tmp_path / "metrics_no_gt.json"
        result = runner.invoke(genad_eval, ["score", str(path), "--split", "all", "--protocol", "all",
                                            "--json", str(metrics), *extra])
        return result, (json.loads(metrics.read_text()) if result.exit_code == 0 else None)

    def rewrite(path, shards_entry):
        write_predictions(path, {**doc["meta"], "shards": shards_entry}, doc["results"])

    result, m = score_without_gt(preds)            # an absolute path
    assert result.exit_code == 0, result.output
    assert _metrics_without_timings(m) == _metrics_without_timings(with_gt)
    # A relative path: against the current directory, then against the predictions file's folder.
    for folder in ("run", "elsewhere"):
        (tmp_path / folder).mkdir()
        rewrite(tmp_path / folder / "rel.json", {"path": "data", "manifest_sha256": digest})
    (tmp_path / "run" / "data").symlink_to(shards, target_is_directory=True)
    monkeypatch.chdir(tmp_path / "run")             # found in the current directory
    result, m = score_without_gt(tmp_path / "elsewhere" / "rel.json")
    assert result.exit_code == 0 and _metrics_without_timings(m) == _metrics_without_timings(with_gt)
    assert "shards: data (meta.shards of" in result.output
    monkeypatch.chdir(tmp_path)                     # found next to the predictions file
    result, m = score_without_gt(Path("run") / "rel.json")
    assert result.exit_code == 0 and _metrics_without_timings(m) == _metrics_without_timings(with_gt)
    assert f"shards: {Path('run') / 'data'} (meta.shards of" in result.output
    # A changed manifest, a missing folder, no entry: clear errors; --gt still works and wins.
    changed = tmp_path / "changed.json"
    rewrite(changed, {"path": str(shards), "manifest_sha256": "0" * 64})
    result, _ = score_without_gt(changed)
    assert result.exit_code == 2
    assert (f"{changed}: meta.shards.manifest_sha256 is {'0' * 64}, but {shards / 'manifest.json'} has {digest}"
            in result.output and "pass --gt" in result.output)
    assert _score(runner, shards, changed, tmp_path)[0]["meta"]["samples"] == 84
    missing = tmp_path / "missing.json"
    rewrite(missing, {"path": "nowhere", "manifest_sha256": digest})
    result, _ = score_without_gt(missing)
    assert result.exit_code == 2 and f"{missing}: meta.shards.path 'nowhere': no shards folder" in result.output
    assert "pass --gt" in result.output
    bare = tmp_path / "bare.json"
    write_predictions(bare, {k: v for k, v in doc["meta"].items() if k != "shards"}, doc["results"])
    result, _ = score_without_gt(bare)
    assert result.exit_code == 2 and f"{bare}: meta has no 'shards' entry" in result.output
    assert "pass --gt" in result.output


def test_bad_input_and_unwritable_outputs_are_one_line_errors(shards, tmp_path):
    runner = CliRunner()
    preds = tmp_path / "cv.json"
    assert runner.invoke(genad_eval, ["baseline", "constant-velocity", "--gt", str(shards), "--out", str(preds),
                                      "--split", "all"]).exit_code == 0
    text = preds.read_text()
    first, second = sorted(json.loads(text)["results"])[:2]

    def error(path, *extra) -> str:
        result = runner.invoke(genad_eval, ["score", str(path), "--gt", str(shards), "--split", "all", *extra])
        assert result.exit_code == 2 and result.stderr.count("\n") == 1, result.output
        return result.stderr

    bad = tmp_path / "bad.json"
    bad.write_text(text.replace(f'"{second}"', f'"{first}"'))
    assert error(bad) == f"error: {bad}: results['{first}']: the sample token appears 2 times (each sample must appear once)\n"
    doc = json.loads(text)
    doc["results"][second]["plan"][3][1] = 1e308
    bad.write_text(json.dumps(doc))
    assert error(bad) == (f"error: {bad}: results['{second}'].plan[3][1]: positions must be within ±10000 m "
                          f"(MAX_COORDINATE), got 1e+308\n")
    doc["results"][second]["plan"][3][1] = "1.5"
    bad.write_text(json.dumps(doc))
    assert error(bad) == f"error: {bad}: results['{second}'].plan[3][1]: expected a number, got the string '1.5'\n"
    # An output the system refuses: the metrics before it are written whole, the refused one not at all.
    (tmp_path / "plain").write_text("")
    message = error(preds, "--json", tmp_path / "m.json", "--markdown", tmp_path / "plain" / "r.md")
    assert message == f"error: --markdown {tmp_path / 'plain' / 'r.md'}: cannot write (File exists)\n"
    assert json.loads((tmp_path / "m.json").read_text())["meta"]["samples"] == 84
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "cv.json", "m.json", "plain"]


SLOW_SCORE = """
import sys, time
from cli.eval import main
from genad_eval import prediction_reader, predictions
read_span, read_chunked = prediction_reader._read_span, prediction_reader.read_chunked
prediction_reader._read_span = lambda span: (time.sleep(0.3), read_span(span))[1]
predictions._read_chunked = lambda path, tokens, workers, chunk_bytes, **kw: read_chunked(path, tokens, workers, 4000, **kw)
main(sys.argv[1:])
"""


@pytest.mark.skipif(not (Path("/dev/shm").is_dir() and os.access("/dev/shm", os.W_OK)), reason="needs /dev/shm")
def test_sigterm_during_a_score_leaves_nothing_in_shared_memory(shards, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    preds = tmp_path / "cv.json"
    assert CliRunner().invoke(genad_eval, ["baseline", "constant-velocity", "--gt", str(shards), "--out", str(preds),
                                           "--split", "all"]).exit_code == 0
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", SLOW_SCORE, "score", str(preds), "--gt", str(shards), "--split",
                             "all", "--workers", "2", "--json", str(tmp_path / "m.json")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    end = time.monotonic() + 60
    while not list(Path("/dev/shm").glob(f"genad-eval-{proc.pid}-*")) and proc.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    time.sleep(0.5)                                                  # the workers are inside their ranges
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM and b"Traceback" not in err, err.decode()
    assert list(Path("/dev/shm").glob(f"genad-eval-{proc.pid}-*")) == [] and not (tmp_path / "m.json").exists()
