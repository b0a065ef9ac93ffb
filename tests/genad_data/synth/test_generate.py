"""The dataset writer: schema fields, scene names and splits, the CLI and its errors."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from cli.data import main as genad_data
from genad_data.nuscenes.schema import TABLE_FIELDS
from genad_data.synth.generate import SynthConfig, scene_names, synthesize


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    summary = synthesize(SynthConfig(out_dir=out, version="v1.0-trainval", num_scenes=3, keyframes_per_scene=3,
                                     write_images=False), progress=False)
    return out, summary


def test_every_record_has_exactly_the_nuscenes_fields(tiny):
    out, summary = tiny
    for table, fields in TABLE_FIELDS.items():
        records = json.loads((out / "v1.0-trainval" / f"{table}.json").read_text())
        assert len(records) == summary.counts[table]
        for rec in records:
            assert set(rec) == set(fields), (table, sorted(set(rec) ^ set(fields)))


def test_counts_follow_from_the_configuration(tiny):
    _, summary = tiny
    c = summary.counts
    assert (c["scene"], c["sample"]) == (3, 9)
    assert c["sample_data"] == c["ego_pose"] == 9 * 7            # LIDAR_TOP + 6 cameras per keyframe
    assert c["calibrated_sensor"] == 3 * 12 and c["sensor"] == 12
    assert (c["category"], c["attribute"], c["visibility"], c["map"]) == (23, 8, 4, 4)


def test_scene_names_are_real_nuscenes_names_by_split(tiny):
    out, _ = tiny
    splits = json.loads((out / "splits.json").read_text())
    assert splits == {"format": "genad.splits", "train": ["scene-0001", "scene-0002"], "val": ["scene-0003"]}
    names = [s["name"] for s in json.loads((out / "v1.0-trainval" / "scene.json").read_text())]
    assert names == ["scene-0001", "scene-0002", "scene-0003"]
    # nuScenes mini: 8 train + 2 val scenes, and no more
    mini = scene_names("v1.0-mini", 10)
    assert len(mini["train"]) == 8 and mini["val"] == ["scene-0103", "scene-0916"]
    with pytest.raises(ValueError, match="10 scene names"):
        scene_names("v1.0-mini", 11)
    # trainval keeps nuScenes' 700:150 proportion
    big = scene_names("v1.0-trainval", 850)
    assert (len(big["train"]), len(big["val"])) == (700, 150)


def test_no_images_writes_no_jpegs_but_keeps_camera_records(tiny):
    out, _ = tiny
    assert not list(out.glob("samples/CAM_*/*.jpg"))
    assert len(list(out.glob("samples/LIDAR_TOP/*.pcd.bin"))) == 9
    sd = json.loads((out / "v1.0-trainval" / "sample_data.json").read_text())
    assert sum(r["fileformat"] == "jpg" for r in sd) == 9 * 6


def test_cli_synth_and_its_errors(tmp_path):
    runner = CliRunner()
    result = runner.invoke(genad_data, ["synth", str(tmp_path / "a"), "--scenes", "1", "--keyframes-per-scene", "2",
                                        "--image-size", "96x54", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "1 scene" in result.output
    assert len(list((tmp_path / "a").glob("samples/CAM_FRONT/*.jpg"))) == 2
    bad_size = runner.invoke(genad_data, ["synth", str(tmp_path / "b"), "--image-size", "big"])
    assert bad_size.exit_code == 2 and "WIDTHxHEIGHT" in bad_size.output
    too_many = runner.invoke(genad_data, ["synth", str(tmp_path / "c"), "--scenes", "11", "--no-images"])
    assert too_many.exit_code == 2 and "v1.0-mini has 10 scene names" in too_many.output
    for group in ([], ["synth"], ["preview"]):
        assert runner.invoke(genad_data, group + ["--help"]).exit_code == 0


def test_simulation_offset_shifts_which_drive_each_scene_is(tiny, tmp_path):
    # scene 0 of a world with offset 1 is the drive of scene 1 of the world without: the same boxes
    base, _ = tiny
    shifted = tmp_path / "shifted"
    synthesize(SynthConfig(out_dir=shifted, version="v1.0-trainval", num_scenes=1, keyframes_per_scene=3,
                           write_images=False, simulation_offset=1), progress=False)

    def drive(root, scene_index):
        tables = {t: json.loads((root / "v1.0-trainval" / f"{t}.json").read_text())
                  for t in ("scene", "sample", "sample_annotation")}
        scene = sorted(tables["scene"], key=lambda r: r["name"])[scene_index]["token"]
        samples = sorted((s for s in tables["sample"] if s["scene_token"] == scene), key=lambda s: s["timestamp"])
        tokens = {s["token"]: k for k, s in enumerate(samples)}
        return sorted((tokens[a["sample_token"]], a["translation"], a["size"], a["rotation"])
                      for a in tables["sample_annotation"] if a["sample_token"] in tokens)

    assert drive(shifted, 0) == drive(base, 1)
    assert drive(shifted, 0) != drive(base, 0)
    with pytest.raises(ValueError, match="simulation-offset"):
        SynthConfig(out_dir=tmp_path / "x", simulation_offset=-1)
