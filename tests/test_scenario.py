"""Scenario files: round trip, checksum, and refusal of malformed files with a precise message."""

import json

import pytest

from dgbench.scenario import format as scenario
from dgbench.scenario.format import ScenarioError
from dgbench.scenario.setups import MAIN_SETUPS, SETUPS, generate_suite
from dgbench.scenario.suites import load_file
from dgbench.seeding import eval_seed, train_seed


def free(q, obstacles):  # a checker that accepts everything: file-format tests need no robot
    return True


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    s = generate_suite(SETUPS["blocks_3_6"], free, n_trials=5)
    path = tmp_path_factory.mktemp("sc") / "blocks_3_6.json"
    scenario.save(s, path)
    return s, path


def test_round_trip_is_exact_and_byte_stable(small, tmp_path):
    s, path = small
    loaded = load_file(path)
    assert loaded == s
    again = tmp_path / "again.json"
    scenario.save(loaded, again)
    assert again.read_bytes() == path.read_bytes()


def test_gzip_file_holds_the_same_suite_and_bytes_are_stable(small, tmp_path):
    """The frozen suites are stored as .json.gz: same content, same checksum, no timestamp in the bytes."""
    s, path = small
    gz = scenario.save(s, tmp_path / "blocks_3_6.json.gz")
    assert gz.read_bytes()[:2] == b"\x1f\x8b"
    assert scenario.read_text(gz) == path.read_text()
    loaded = load_file(gz)
    assert loaded == s and loaded.checksum == load_file(path).checksum
    again = scenario.save(loaded, tmp_path / "again.json.gz")
    assert again.read_bytes() == gz.read_bytes()


def test_damaged_gzip_is_refused(small, tmp_path):
    s, _ = small
    gz = scenario.save(s, tmp_path / "blocks_3_6.json.gz")
    cut = tmp_path / "cut.json.gz"
    cut.write_bytes(gz.read_bytes()[: gz.stat().st_size // 2])
    _refused(cut, match="not a valid gzip file")
    plain = tmp_path / "plain.json.gz"
    plain.write_text(scenario.dumps(s))
    _refused(plain, match="not a valid gzip file")


def _edit(path, tmp_path, fn, fix_checksum=True):
    raw = json.loads(path.read_text())
    fn(raw)
    out = tmp_path / "edited.json"
    if fix_checksum:  # re-sign, so that the validator (not the checksum) must catch the problem
        raw["checksum"] = scenario.raw_checksum(raw["format_version"], raw["setup"], raw["generator"], raw["trials"])
    out.write_text(json.dumps(raw))
    return out


def _refused(path, trial=None, field=None, match=None):
    with pytest.raises(ScenarioError) as e:
        load_file(path)
    msg = str(e.value)
    assert str(path) in msg
    assert e.value.trial == trial
    assert e.value.field == field
    if match:
        assert match in msg
    return msg


def test_wrong_checksum_is_refused(small, tmp_path):
    _, path = small

    def nudge(raw):
        raw["trials"][2]["trajectory"]["speed"] = 0.03

    _refused(_edit(path, tmp_path, nudge, fix_checksum=False), field="checksum", match="does not match")


def test_not_json_is_refused(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    _refused(p, match="not valid JSON")


def test_nan_anywhere_is_refused_by_name(small, tmp_path):
    _, path = small
    edited = _edit(path, tmp_path, lambda raw: raw["generator"].update(seed=float("nan")), fix_checksum=False)
    _refused(edited, match="NaN is not a number")


def test_missing_top_level_field(small, tmp_path):
    _, path = small
    raw = json.loads(path.read_text())
    del raw["checksum"]
    p = tmp_path / "m.json"
    p.write_text(json.dumps(raw))
    _refused(p, field="checksum", match="missing")


@pytest.mark.parametrize(
    "edit,trial,field,match",
    [
        (lambda r: r["trials"][3].pop("robot_start"), 3, "robot_start", "missing"),
        (lambda r: r["trials"][1]["trajectory"].pop("speed"), 1, "trajectory.speed", "missing"),
        (lambda r: r["trials"][1]["trajectory"].__setitem__("r", 0.9), 1, "trajectory.r", "outside"),
        (lambda r: r["trials"][4]["trajectory"].__setitem__("direction", 0), 4, "trajectory.direction", "+1 or -1"),
        (lambda r: r["trials"][0]["trajectory"].__setitem__("kind", "spiral"), 0, "trajectory.kind", "unknown"),
        (lambda r: r["trials"][2]["obstacles"][0].__setitem__("shape", "sphere"), 2, "obstacles[0].shape", "unknown shape"),
        (lambda r: r["trials"][2]["obstacles"][1].__setitem__("size", [0.1, 0.1]), 2, "obstacles[1].size", "3 finite"),
        (lambda r: r["trials"][2]["obstacles"][1].__setitem__("size", [0.1, 0.1, 0.3]), 2, "obstacles[1].size", "outside"),
        (lambda r: r["trials"][0]["obstacles"][0].__setitem__("orientation", [0, 0, 0, 2]), 0, "obstacles[0].orientation", "unit"),
        (lambda r: r["trials"][0].__setitem__("object", "banana"), 0, "object", "unknown object"),
        (lambda r: r["trials"][0].__setitem__("robot_start", [0, 0, 4.0, 0, 0, 0]), 0, "robot_start", "[-pi, pi]"),
        (lambda r: r["trials"][0].__setitem__("seed", "7"), 0, "seed", "expected int"),
        (lambda r: r["trials"][1].__setitem__("obstacles", []), 1, "obstacles", "3-6"),
    ],
)
def test_bad_trial_fields_are_named(small, tmp_path, edit, trial, field, match):
    _, path = small
    _refused(_edit(path, tmp_path, edit), trial=trial, field=field, match=match)


def test_training_seed_space_is_disjoint_from_evaluation():
    evals = {eval_seed(s, 2026, k) for s in SETUPS for k in range(2000)}
    trains = {train_seed(s, k) for s in MAIN_SETUPS for k in range(20000)}
    assert len(evals) == len(SETUPS) * 2000
    assert not evals & trains
