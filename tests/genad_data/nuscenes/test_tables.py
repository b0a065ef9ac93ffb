"""Loading the tables: every record checked once (object, fields present, kinds), bad records set aside by a
lenient load and charged to their samples, table-level records always an error."""
from __future__ import annotations

import json

import pytest

from genad_data.convert.boxes import box_columns
from genad_data.convert.ego import ego_columns, keyframe_ego2global
from genad_data.nuscenes.schema import FIELD_KINDS, SKIPPABLE_TABLES
from genad_data.nuscenes.tables import DatasetError, NuScenesTables
from tests.genad_data.convert.test_ego import VERSION, TinyDataset

#: Every (table, field) that genad reads, but the token (tested on its own).
READ_FIELDS = [(t, f) for t, kinds in FIELD_KINDS.items() for f in kinds if f != "token"]


def _dataset(tmp_path) -> tuple[TinyDataset, list[str]]:
    """A 3-sample scene with a car track on every sample: every table has records."""
    ds = TinyDataset(tmp_path)
    samples = ds.add_scene("scene-0061", [(100.0 + 4.0 * k, 50.0, 0.1) for k in range(3)])
    ds.add_track("vehicle.car", {s: (110.0 + 4.0 * k, 52.0, 0.8, 0.0) for k, s in enumerate(samples)})
    return ds, samples


def _message(exc: pytest.ExceptionInfo, tmp_path, table: str) -> str:
    message = str(exc.value)
    assert str(tmp_path / VERSION / f"{table}.json") in message and "\n" not in message
    return message


def test_the_dataset_helper_loads(tmp_path):
    ds, _ = _dataset(tmp_path)
    tables = ds.load()
    assert all(tables.records[t] for t in FIELD_KINDS) and not any(tables.bad.values())


@pytest.mark.parametrize(("table", "field"), READ_FIELDS, ids=[f"{t}.{f}" for t, f in READ_FIELDS])
def test_a_missing_field_names_file_record_and_field(tmp_path, table, field):
    ds, _ = _dataset(tmp_path)
    record = ds.t[table][-1]
    del record[field]
    with pytest.raises(DatasetError) as exc:
        ds.load()
    assert f"record {record['token']!r}: field {field!r} is missing" in _message(exc, tmp_path, table)


@pytest.mark.parametrize(("table", "field", "value"), [
    ("ego_pose", "timestamp", "1531000000000000"), ("sample", "timestamp", 1.5e15), ("sample", "timestamp", True),
    ("sample", "next", None), ("sample", "scene_token", 7), ("scene", "name", ["scene-0061"]),
    ("log", "location", None), ("sample_data", "is_key_frame", 1), ("sample_data", "width", "1600"),
    ("sample_data", "height", False), ("sample_annotation", "num_lidar_pts", "5"),
    ("sample_annotation", "attribute_tokens", "attr-vehicle.moving"), ("sample_annotation", "attribute_tokens", [3]),
    ("map", "log_tokens", "log-0"), ("calibrated_sensor", "camera_intrinsic", [[1266.0, 0, 816], [0, "1266", 491],
                                                                               [0, 0, 1]]),
    ("calibrated_sensor", "camera_intrinsic", [1.0, 2.0]), ("sensor", "channel", {"name": "CAM_FRONT"}),
])
def test_a_wrong_kind_is_refused_not_converted(tmp_path, table, field, value):
    ds, _ = _dataset(tmp_path)
    record = ds.t[table][-1]
    record[field] = value
    with pytest.raises(DatasetError) as exc:
        ds.load()
    assert f"record {record['token']!r}: field {field!r} must be" in _message(exc, tmp_path, table)
    assert repr(value) in str(exc.value)


@pytest.mark.parametrize("record", [["token", "x"], "sample-1", None, 3])
def test_a_record_that_is_not_an_object(tmp_path, record):
    ds, _ = _dataset(tmp_path)
    ds.t["sample"].insert(1, record)
    for check in (True, False):            # not even --skip-bad can skip what has no token
        with pytest.raises(DatasetError, match=r"sample\.json: record 1 is not a JSON object"):
            ds.load(check_references=check)


@pytest.mark.parametrize(("value", "problem"), [(None, "must be a non-empty string"), ("", "must be a non-empty"),
                                                (5, "must be a non-empty string, got 5")])
def test_a_bad_or_missing_token(tmp_path, value, problem):
    ds, _ = _dataset(tmp_path)
    if value is None:
        del ds.t["ego_pose"][2]["token"]
        problem = "is missing"
    else:
        ds.t["ego_pose"][2]["token"] = value
    with pytest.raises(DatasetError, match=rf"ego_pose\.json: record 2: field 'token' {problem}"):
        ds.load(check_references=False)


def test_a_repeated_token_is_an_error_not_an_overwrite(tmp_path):
    ds, _ = _dataset(tmp_path)
    ds.t["sample_annotation"].append(dict(ds.t["sample_annotation"][0]))
    token = ds.t["sample_annotation"][0]["token"]
    with pytest.raises(DatasetError, match=rf"sample_annotation\.json: record '{token}': field 'token' is not unique"):
        ds.load(check_references=False)


def test_unreadable_table(tmp_path):
    ds, _ = _dataset(tmp_path)
    ds.load()
    (tmp_path / VERSION / "log.json").write_bytes(b"\xff\xfe[")
    with pytest.raises(DatasetError, match=r"log\.json: cannot read"):
        NuScenesTables.load(tmp_path, VERSION)


# ------------------------------------------------------------------------------ lenient load (--skip-bad)

def test_a_bad_annotation_costs_its_sample_and_the_samples_that_reach_it(tmp_path):
    ds, samples = _dataset(tmp_path)
    ann = ds.t["sample_annotation"][1]           # on sample 1
    del ann["size"]
    tables = ds.load(check_references=False)
    assert ann["token"] not in tables.by_token["sample_annotation"]
    assert ann["token"] not in tables.annotation_tokens(samples[1])
    problem = f"record {ann['token']!r}: field 'size' is missing"
    for k in (0, 1):      # sample 1 has it, sample 0 reaches it as a future box and for its velocity
        sample = tables.get("sample", samples[k])
        with pytest.raises(DatasetError, match=problem):
            box_columns(tables, sample, keyframe_ego2global(tables, sample))
    with pytest.raises(DatasetError, match=problem):    # the sample is skipped whole, from its first column
        ego_columns(tables, [tables.get("sample", s) for s in samples], 1, None)
    last = tables.get("sample", samples[2])               # sample 2 reaches it only as its velocity's prev
    with pytest.raises(DatasetError, match=problem):
        box_columns(tables, last, keyframe_ego2global(tables, last))


def test_a_bad_keyframe_sample_data_record_is_the_reason_its_sample_is_skipped(tmp_path):
    ds, samples = _dataset(tmp_path)
    sd = next(r for r in ds.t["sample_data"] if r["sample_token"] == samples[1] and "CAM_BACK" in r["token"])
    sd["timestamp"] = "1531000000000000"
    tables = ds.load(check_references=False)
    scene = [tables.get("sample", s) for s in samples]
    ego_columns(tables, scene, 0, None)                  # its neighbours do not need the camera record
    with pytest.raises(DatasetError, match=rf"sample_data\.json: record {sd['token']!r}: field 'timestamp' must be"):
        ego_columns(tables, scene, 1, None)


def test_a_bad_sample_fails_whoever_reads_it_with_its_own_problem(tmp_path):
    ds, samples = _dataset(tmp_path)
    del ds.t["sample"][1]["next"]
    tables = ds.load(check_references=False)
    with pytest.raises(DatasetError, match=rf"sample\.json: record {samples[1]!r}: field 'next' is missing"):
        tables.get("sample", samples[1])
    assert tables.bad["sample"] == {samples[1]: tables.bad["sample"][samples[1]]}


@pytest.mark.parametrize(("table", "field"), [("sample_annotation", "sample_token"), ("sample_data", "sample_token")])
def test_a_bad_record_without_its_sample_cannot_be_skipped(tmp_path, table, field):
    ds, _ = _dataset(tmp_path)
    del ds.t[table][0][field]
    with pytest.raises(DatasetError, match="names no sample, so it cannot be skipped"):
        ds.load(check_references=False)


@pytest.mark.parametrize(("table", "field"), [(t, f) for t, f in READ_FIELDS if t not in SKIPPABLE_TABLES])
def test_a_bad_table_level_record_is_an_error_even_when_lenient(tmp_path, table, field):
    ds, _ = _dataset(tmp_path)
    del ds.t[table][0][field]
    with pytest.raises(DatasetError, match=rf"field {field!r} is missing \(a {table} record cannot be skipped\)"):
        ds.load(check_references=False)


def test_tables_written_by_json_round_trip_unchanged(tmp_path):
    """The checks keep records as loaded (order, values) when nothing is bad."""
    ds, _ = _dataset(tmp_path)
    tables = ds.load()
    for name in FIELD_KINDS:
        assert list(tables.records[name]) == json.loads((tmp_path / VERSION / f"{name}.json").read_text())


# ------------------------------------------------------------------------------ streamed tables (sweeps, blocks)

def _add_sweeps(ds: TinyDataset, per_sample: int = 3) -> list[dict]:
    """Non-keyframe LIDAR_TOP records (each with its own ego pose) after every keyframe, linked into the chain."""
    sweeps = []
    for sd in [r for r in ds.t["sample_data"] if r["token"].startswith("sd-LIDAR_TOP")]:
        pose = next(p for p in ds.t["ego_pose"] if p["token"] == sd["ego_pose_token"])
        prev, after = sd, sd["next"]
        for j in range(per_sample):
            token = f"sweep-{sd['token']}-{j}"
            ds.t["ego_pose"].append(dict(pose, token=token, timestamp=pose["timestamp"] + 50_000 * (j + 1)))
            rec = dict(sd, token=token, ego_pose_token=token, timestamp=sd["timestamp"] + 50_000 * (j + 1),
                       is_key_frame=False, prev=prev["token"], next="")
            prev["next"] = token
            ds.t["sample_data"].append(rec)
            sweeps.append(rec)
            prev = rec
        prev["next"] = after
        if after:
            next(r for r in ds.t["sample_data"] if r["token"] == after)["prev"] = prev["token"]
    return sweeps


def test_a_keyframes_only_load_keeps_the_keyframes_and_their_poses_and_counts_every_record(tmp_path):
    ds, samples = _dataset(tmp_path)
    sweeps = _add_sweeps(ds)
    ds.load()                                                       # writes the tables; all checks pass
    full = NuScenesTables.load(tmp_path, VERSION)
    lean = NuScenesTables.load(tmp_path, VERSION, sweeps=False, channels=("LIDAR_TOP", "CAM_FRONT"))
    assert len(full.records["sample_data"]) == len(ds.t["sample_data"])
    kept = [r for r in ds.t["sample_data"] if r["is_key_frame"] and r["token"].split("-")[1] in ("LIDAR_TOP", "CAM_FRONT")]
    assert lean.records["sample_data"] == kept and len(kept) == 2 * len(samples)
    assert lean.records["ego_pose"] == [p for p in ds.t["ego_pose"] if p["token"] in {r["token"] for r in kept}]
    assert lean.counts == full.counts and lean.counts["sample_data"] == len(ds.t["sample_data"])
    assert lean.counts["ego_pose"] == len(ds.t["ego_pose"]) and len(sweeps) == 3 * len(samples)
    assert lean.sample_data_by_channel == {s: {c: v for c, v in full.sample_data_by_channel[s].items()
                                               if c in ("LIDAR_TOP", "CAM_FRONT")} for s in samples}


@pytest.mark.parametrize("field", ["ego_pose_token", "prev", "next"])
def test_a_dangling_reference_of_a_sweep_is_still_an_error(tmp_path, field):
    ds, _ = _dataset(tmp_path)
    sweep = _add_sweeps(ds)[1]
    sweep[field] = "nowhere"
    with pytest.raises(DatasetError) as exc:
        ds.load()
    message = _message(exc, tmp_path, "sample_data")
    assert f"record {sweep['token']} field {field!r} refers to missing" in message and "'nowhere'" in message
    with pytest.raises(DatasetError, match=f"record {sweep['token']} field {field!r}"):
        NuScenesTables.load(tmp_path, VERSION, sweeps=False)


@pytest.mark.parametrize("table", ["sample_data", "ego_pose", "sample_annotation"])
def test_a_token_repeated_in_another_block_is_an_error(tmp_path, monkeypatch, table):
    monkeypatch.setattr("genad_data.nuscenes.json_chunks.CHUNK_BYTES", 300)     # a few records per block
    ds, _ = _dataset(tmp_path)
    _add_sweeps(ds)
    records = ds.t[table]
    copy = dict(records[-1], token=records[0]["token"])
    if table == "sample_data":
        copy["is_key_frame"] = False
    records.append(copy)
    with pytest.raises(DatasetError, match=rf"record {records[0]['token']!r}: field 'token' is not unique "
                                           rf"\(record {len(records) - 1} repeats it\)"):
        ds.load(check_references=False)


def test_small_blocks_load_what_one_block_loads(tmp_path, monkeypatch):
    ds, samples = _dataset(tmp_path)
    _add_sweeps(ds)
    one = ds.load()
    monkeypatch.setattr("genad_data.nuscenes.json_chunks.CHUNK_BYTES", 200)
    many = NuScenesTables.load(tmp_path, VERSION)
    for name in FIELD_KINDS:
        assert list(many.records[name]) == list(one.records[name]) == json.loads(
            (tmp_path / VERSION / f"{name}.json").read_text()), name
    assert [many.annotation_tokens(s) for s in samples] == [one.annotation_tokens(s) for s in samples]


def test_a_parallel_load_loads_what_a_sequential_one_loads(tmp_path):
    ds, samples = _dataset(tmp_path)
    _add_sweeps(ds)
    one = ds.load()
    two = NuScenesTables.load(tmp_path, VERSION, parallel=True)
    for name in FIELD_KINDS:
        assert list(two.records[name]) == list(one.records[name]), name
    assert two.counts == one.counts
    assert [two.annotation_tokens(s) for s in samples] == [one.annotation_tokens(s) for s in samples]
    assert two.by_token["sample_annotation"][one.annotations.tokens[1]] == one.annotations[1]


@pytest.mark.parametrize("table", ["sample_annotation", "sample_data"])
def test_a_parallel_load_raises_the_first_tables_error_and_sets_aside_the_same(tmp_path, table):
    ds, samples = _dataset(tmp_path)
    del ds.t["sample_annotation"][1]["size"]
    del ds.t["sample_data"][3]["width"]
    ds.load(check_references=False)
    with pytest.raises(DatasetError, match=r"sample_annotation\.json: .* field 'size' is missing"):
        NuScenesTables.load(tmp_path, VERSION, parallel=True)
    one = NuScenesTables.load(tmp_path, VERSION, check_references=False)
    two = NuScenesTables.load(tmp_path, VERSION, check_references=False, parallel=True)
    assert two.bad == one.bad and two.sample_problems == one.sample_problems and any(two.bad[table].values())


def _small_ranges(monkeypatch) -> None:
    """Blocks of a few records and byte ranges of ~1 kB: a tiny dataset is read in many pieces."""
    monkeypatch.setattr("genad_data.nuscenes.json_chunks.CHUNK_BYTES", 400)
    monkeypatch.setattr("genad_data.nuscenes.json_chunks._SEARCH_BYTES", 1000)


def test_byte_ranges_read_in_parallel_load_what_one_pass_loads(tmp_path, monkeypatch):
    ds, samples = _dataset(tmp_path)
    _add_sweeps(ds, per_sample=6)
    one = ds.load()
    _small_ranges(monkeypatch)
    from genad_data.nuscenes.json_chunks import record_ranges
    assert len(record_ranges(tmp_path / VERSION / "sample_data.json", 4)) == 4
    two = NuScenesTables.load(tmp_path, VERSION, parallel=True, sweeps=False)
    lean = NuScenesTables.load(tmp_path, VERSION, sweeps=False)
    for name in FIELD_KINDS:
        assert list(two.records[name]) == list(lean.records[name]), name
    assert two.counts == one.counts == lean.counts
    assert list(one.records["sample_data"])[:1] and len(two.records["sample_data"]) < len(one.records["sample_data"])


@pytest.mark.parametrize(("table", "index"), [("sample_data", -2), ("ego_pose", -3), ("sample_annotation", 2)])
def test_an_error_in_a_later_range_is_the_error_of_a_sequential_load(tmp_path, monkeypatch, table, index):
    ds, _ = _dataset(tmp_path)
    _add_sweeps(ds, per_sample=6)
    ds.t[table][index]["timestamp" if table != "sample_annotation" else "num_lidar_pts"] = "7"
    with pytest.raises(DatasetError) as sequential:
        ds.load()
    _small_ranges(monkeypatch)
    with pytest.raises(DatasetError) as parallel:
        NuScenesTables.load(tmp_path, VERSION, parallel=True, sweeps=False)
    assert str(parallel.value) == str(sequential.value) and f"{table}.json" in str(parallel.value)
