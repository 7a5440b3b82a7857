"""A hidden suite: made from a 128-bit seed drawn from the OS, the seed kept beside the files
(owner-only) and never in them, refused over the frozen suites, checked, run and scored."""

import gzip
import json
import stat

import pytest
from click.testing import CliRunner

from dgbench.cli import main
from dgbench.scenario import format as scenario
from dgbench.scenario.setups import HIDDEN_SEED, SEED_FILE, SETUPS, generate_trial
from dgbench.scenario.suites import load_setup, read_header, scenarios_dir, setup_path
from dgbench.seeding import eval_seed
from dgbench.sim.clearance import RobotClearance

SETUP = "household"


def _make(out, *extra, trials=2):
    return CliRunner().invoke(main, ["make-scenarios", "--setup", SETUP, "--trials", str(trials), "--workers", "1", "--out", str(out), *extra])


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    out = tmp_path_factory.mktemp("hidden") / "suite"
    res = _make(out, "--seed", "random")
    assert res.exit_code == 0, res.output
    return out


def test_the_seed_is_128_random_bits_kept_owner_only_and_not_in_the_files(hidden):
    seed_file = hidden / SEED_FILE
    seed = int(seed_file.read_text())
    assert 2**64 < seed < 2**128  # fails by chance with probability 2^-64
    assert stat.S_IMODE(seed_file.stat().st_mode) == 0o600
    path = setup_path(SETUP, hidden)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and stat.S_IMODE(hidden.stat().st_mode) == 0o700
    text = gzip.decompress(path.read_bytes()).decode()
    assert str(seed) not in text and hex(seed)[2:] not in text
    head = read_header(SETUP, hidden)
    assert head["generator"]["seed"] == HIDDEN_SEED and head["generator"]["n_trials"] == 2
    # The trials are the generator's for that seed: trial k from eval_seed(setup, seed, k).
    suite = load_setup(SETUP, hidden)
    check = RobotClearance()
    for k, t in enumerate(suite.trials):
        assert t.seed == eval_seed(SETUP, seed, k)
        assert scenario.trial_to_dict(t) == json.loads(json.dumps(scenario.trial_to_dict(generate_trial(SETUPS[SETUP], k, t.seed, check))))


def test_two_random_suites_differ(hidden, tmp_path):
    res = _make(tmp_path / "other", "--seed", "random")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "other" / SEED_FILE).read_text() != (hidden / SEED_FILE).read_text()
    assert read_header(SETUP, tmp_path / "other")["checksum"] != read_header(SETUP, hidden)["checksum"]


def test_a_hidden_suite_checks_identical_with_its_seed_read_back(hidden):
    res = _make(hidden, "--seed", "hidden", "--check")
    assert res.exit_code == 0 and "identical" in res.output, res.output


@pytest.mark.parametrize(
    "args, match",
    [
        (["--seed", "random"], "must not replace the frozen public suites"),
        (["--seed", "hidden", "--check"], "must not replace the frozen public suites"),
    ],
)
def test_a_hidden_suite_is_refused_over_the_frozen_folder(args, match):
    before = setup_path(SETUP).read_bytes()
    res = _make(scenarios_dir(), *args)
    assert res.exit_code == 2 and match in res.output, res.output
    assert not (scenarios_dir() / SEED_FILE).exists() and setup_path(SETUP).read_bytes() == before


def test_refusals_name_the_problem(hidden, tmp_path):
    seed = (hidden / SEED_FILE).read_text()
    res = _make(hidden, "--seed", "random")
    assert res.exit_code == 2 and "already holds a hidden suite's seed" in res.output, res.output
    assert (hidden / SEED_FILE).read_text() == seed
    res = _make(tmp_path / "new", "--seed", "random", "--check")
    assert res.exit_code == 2 and "nothing to check" in res.output and not (tmp_path / "new").exists(), res.output
    res = _make(tmp_path / "none", "--seed", "hidden")
    assert res.exit_code == 2 and "holds no hidden suite" in res.output, res.output
    res = _make(tmp_path / "none", "--seed", "12ab")
    assert res.exit_code == 2 and "not a non-negative integer" in res.output, res.output


def test_a_hidden_suite_runs_and_scores_under_its_own_digest(hidden, tmp_path):
    results = tmp_path / "scores"
    r = CliRunner()
    out = r.invoke(main, ["run", "--agent", "random", "--setup", SETUP, "--scenarios", str(hidden), "--trials", "2", "--workers", "1", "--out", str(results)])
    assert out.exit_code == 0, out.output
    out = r.invoke(main, ["score", "--results", str(results), "--no-plot"])
    assert out.exit_code == 0, out.output
    digest = read_header(SETUP, hidden)["checksum"][:12]
    board = (results / "LEADERBOARD.md").read_text()
    assert f"`{digest}`" in board and "frozen public suite" not in board
