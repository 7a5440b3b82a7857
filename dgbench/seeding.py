"""Seeds derived from names, so that every random draw is reproducible and independent.

A seed is the first 63 bits of SHA-256 over the keys' text: stable across platforms, NumPy
versions and processes, and two different key tuples collide with negligible probability.
Frozen evaluation trials use keys starting with "eval", training scenes keys starting with
"train", so training can never redraw an evaluation trial.

A suite seed may be any integer: the frozen suites use a small public one, a hidden suite a
128-bit one from the OS's random source (`random_suite_seed`), too many to search against what
an agent observes.
"""

from __future__ import annotations

import hashlib
import secrets

import numpy as np


def derive_seed(*keys: object) -> int:
    """A 63-bit seed from an ordered tuple of keys (ints, strings)."""
    text = "\x1f".join(repr(k) for k in keys)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 1


def rng_for(seed: int, purpose: str) -> np.random.Generator:
    """The generator for one purpose ("scene", "noise", "planner", ...) of one trial seed."""
    return np.random.default_rng(derive_seed(seed, purpose))


def eval_seed(setup: str, suite_seed: int, trial_id: int) -> int:
    return derive_seed("eval", setup, suite_seed, trial_id)


def random_suite_seed() -> int:
    """A hidden suite's seed: 128 bits from the OS's random source (`secrets`), never derived."""
    return secrets.randbits(128)


def train_seed(setup: str, index: int) -> int:
    return derive_seed("train", setup, index)
