"""dgbench replay: a stored trial rerun headless and rendered, checked against its stored row."""

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from dgbench.plugins import prepare_agent
from dgbench.results.store import ResultsError
from dgbench.runner import LocalPool, RunSpec, run
from dgbench.video import ReplayOptions, replay

SETUP = "blocks_3_6"


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    spec = RunSpec(SETUP, prepare_agent("fixed", {"look_ahead": 2.0, "time_budget": 0.2}, check=False), iterations="none")
    run(spec, 1, str(out), LocalPool(1))
    return Path(out) / SETUP / f"{spec.agent_label}.parquet"


@pytest.mark.slow  # end to end, minutes of the fast subset's budget: `python -m pytest -m slow`
def test_a_replay_renders_every_other_frame_of_the_stored_trial(stored, tmp_path):
    row = pq.read_table(stored).to_pylist()[0]
    result = replay(stored, 0, tmp_path / "e.gif", ReplayOptions(160, 120, every=2, stills=4))
    frames = int(row["episode_time"] * 16) // 2 + 1  # 16 Hz frames from t = 0, every other, and the outcome
    assert abs(result.frames - (frames + 1)) <= 1, (result.frames, frames)
    with Image.open(result.path) as gif:
        assert gif.size == (160, 120)
    assert result.trial["trial_id"] == 0
    with Image.open(tmp_path / "e_stills.png") as strip:  # the scene at 4 moments, the outcome's last
        assert strip.size == (4 * 160, 120)


def test_a_replay_that_does_not_reproduce_the_stored_row_is_refused(stored, tmp_path):
    table = pq.read_table(stored)
    bad = tmp_path / SETUP / stored.name
    bad.parent.mkdir()
    i = table.schema.get_field_index("collision_checks")
    checks = [c + 1 for c in table.column(i).to_pylist()]
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(checks, table.schema.field(i).type)), bad)
    for suffix in (".run.json",):
        (bad.parent / (stored.name.removesuffix(".parquet") + suffix)).write_bytes(
            (stored.parent / (stored.name.removesuffix(".parquet") + suffix)).read_bytes())
    with pytest.raises(ResultsError, match="collision_checks"):
        replay(bad, 0, tmp_path / "bad.gif", ReplayOptions(96, 72, every=8))
    with pytest.raises(ResultsError, match="GIF"):
        replay(stored, 0, tmp_path / "e.mp4")
