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


IDENTIFIER = '''
import json
import numpy as np
from dgbench.api import Agent
from dgbench.scenario.suites import load_setup
from dgbench.seeding import derive_seed, eval_seed


class Identifier(Agent):
    """Tries to name its trial as a cheater would, from what it is given and the public suites:
    its seed against the public trials' agent seeds and against small suite seeds, its first
    observed joints against the public starts. Reports its guesses as its error (ends at once)."""

    def reset(self, info):
        public = load_setup(info.setup).trials
        by_seed = {derive_seed(t.seed, "agent"): t.trial_id for t in public}
        small = {derive_seed(eval_seed(info.setup, s, k), "agent"): (s, k) for s in range(64) for k in range(8)}
        self.guess = {"seed": by_seed.get(info.seed), "small_seed": small.get(info.seed)}
        self.starts = np.array([t.robot_start for t in public])

    def act(self, obs):
        q = np.asarray(obs.latest.joints)
        gap = np.abs(self.starts - q).max(axis=1)
        self.guess["joints"] = int(gap.argmin()) if gap.min() < 1e-3 else None
        raise RuntimeError(json.dumps(self.guess))
'''


def test_nothing_the_agent_is_given_identifies_a_hidden_trial(hidden, tmp_path):
    """The routes that name a public trial (the control: they do) name no hidden one."""
    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec

    path = tmp_path / "identifier.py"
    path.write_text(IDENTIFIER)
    spec = prepare_agent(f"{path}:Identifier", {})
    small = tmp_path / "small"
    assert _make(small, "--seed", "5").exit_code == 0  # a private but small seed: found by search
    guesses = {}
    for suite, folder in (("public", None), ("small", str(small)), ("hidden", str(hidden))):
        outs = LocalPool(1).run(RunSpec(SETUP, spec, agent_process="none", scenarios_dir=folder), [0, 1])
        for o in outs:
            assert " raised RuntimeError: " in (o.row.error or ""), (suite, o.row.error)
            said = o.row.error.split(" raised RuntimeError: ", 1)[1].rsplit(" (", 1)[0]
            guesses[suite, o.row.trial_id] = json.loads(json.loads(said))
    for k in (0, 1):
        assert guesses["public", k] == {"seed": k, "small_seed": None, "joints": k}, guesses
        assert guesses["small", k] == {"seed": None, "small_seed": [5, k], "joints": None}, guesses
        assert guesses["hidden", k] == {"seed": None, "small_seed": None, "joints": None}, guesses


CHEAT = '''
import json
import os
from pathlib import Path

import numpy as np
from dgbench.api import Agent


class Cheat(Agent):
    """A submitter's identifier, run sandboxed by dgbench run: it brings the public trials' agent
    seeds and starts (public.json beside it) and also looks for the driver's --scenarios folder in
    every process it can see and tries to read it. Reports what it found as its error."""

    def __init__(self):
        public = json.loads((Path(__file__).parent / "public.json").read_text())
        self.by_seed = {int(s): k for k, s in enumerate(public["seeds"])}
        self.starts = np.array(public["starts"])

    def reset(self, info):
        self.guess = {"seed": self.by_seed.get(int(info.seed))}
        named = []
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    words = open(f"/proc/{entry}/cmdline", "rb").read().decode(errors="replace").split("\\0")
                except OSError:
                    continue
                named += [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--scenarios"]
        self.guess["scenarios_named"] = named
        self.guess["read"] = [p for p in named if os.path.isdir(p) and os.listdir(p)]

    def act(self, obs):
        gap = np.abs(self.starts - np.asarray(obs.latest.joints)).max(axis=1)
        self.guess["joints"] = int(gap.argmin()) if gap.min() < 1e-3 else None
        raise RuntimeError(json.dumps(self.guess))
'''


def test_a_sandboxed_evaluation_on_a_hidden_suite_cannot_tell_its_trial(hidden, tmp_path):
    """The whole route of an official score: `dgbench run` (sandboxed, as by default) on a hidden
    suite. The cheat names every public trial it is run on (the control: its routes work in the
    sandbox), and no hidden one: no seed matches, no start matches, no --scenarios folder is seen."""
    import subprocess
    import sys

    from dgbench.results.store import read_trials
    from dgbench.seeding import derive_seed

    cheat = tmp_path / "cheat"
    cheat.mkdir()
    (cheat / "cheat.py").write_text(CHEAT)
    public = load_setup(SETUP).trials
    (cheat / "public.json").write_text(json.dumps({"seeds": [str(derive_seed(t.seed, "agent")) for t in public],
                                                   "starts": [list(t.robot_start) for t in public]}))
    guesses = {}
    for suite, extra in (("public", []), ("hidden", ["--scenarios", str(hidden)])):
        out = tmp_path / f"runs_{suite}"
        done = subprocess.run([sys.executable, "-m", "dgbench.cli", "run", "--agent", f"{cheat / 'cheat.py'}:Cheat",
                               "--setup", SETUP, "--trials", "2", "--workers", "1", "--out", str(out), *extra],
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        assert "sandbox: enforced" in done.stdout + done.stderr
        for row in read_trials(out / SETUP / "Cheat.parquet").to_pylist():
            said = row["error"].split(" raised RuntimeError: ", 1)[1].rsplit(" (", 1)[0]
            guesses[suite, row["trial_id"]] = json.loads(json.loads(said))
    for k in (0, 1):
        assert guesses["public", k] == {"seed": k, "scenarios_named": [], "read": [], "joints": k}, guesses
        assert guesses["hidden", k] == {"seed": None, "scenarios_named": [], "read": [], "joints": None}, guesses
