"""Single-seed training is bit-identical to the code before the run-folder and loop rewrite
(issues 10 and 15): digests of the final networks of five tiny trainings, compared with the
digests commit 86fb2a9 computed for the same configurations.

Bit-level results belong to one JAX build and processor (XLA compiles for the host; a wider vector
unit sums in another order), so tests/data/reference_digests.json holds one entry per
``digest_key`` (benchmarks/record_updates.py's ``jax <version> <backend> <processor>``), each made
from a named commit by benchmarks/record_reference_digests.py. On a platform without an entry the
test skips with the line that says how to record one (``make digests``); under CI (``CI=true``) it
fails, so CI never silently runs no bit-identity check (issues 32 and 42).

``official-code`` gained D8 and D9 after that commit (deliberate changes of behaviour); its digest
is checked with both turned back off, which is what that commit trained (``ADDED_LATER``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import no_digests_for_this_platform

# The configurations and digest are the recorder's own functions, so the test computes exactly
# what the recorded commit computed.
from benchmarks import record_reference_digests as reference
from benchmarks import record_updates


@pytest.mark.parametrize("name", reference.CASES)
def test_final_networks_match_the_reference_digest(name: str, tmp_path: Path) -> None:
    key = record_updates.digest_key()
    entry = reference.stored().get(key)
    if entry is None:
        no_digests_for_this_platform("reference", key)
    assert name in entry["digests"], f"{key} has no digest for {name}: run `{reference.REGENERATE}`"
    got = reference.final_network_digest(name, tmp_path / "run")
    assert got == entry["digests"][name], f"{name} differs from {entry['commit'][:7]}'s training"
