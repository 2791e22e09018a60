"""Single-seed training is bit-identical to the code before the run-folder and loop rewrite
(issues 10 and 15): digests of the final networks of five tiny trainings, compared with the
digests commit 86fb2a9 computed for the same configurations.

Bit-level results belong to one JAX build and processor (XLA compiles for the host; a wider vector
unit sums in another order), so tests/data/reference_digests.json holds one entry per
``digest_key`` (benchmarks/record_updates.py's ``jax <version> <backend> <processor>``), each made
from a named commit by benchmarks/record_reference_digests.py. A machine or JAX without an entry
fails (issue 32: a fresh install must not silently run no bit-identity check); the message names
the command that records one.

``official-code`` gained D8 and D9 after that commit (deliberate changes of behaviour); its digest
is checked with both turned back off, which is what that commit trained (``ADDED_LATER``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

# Scripts beside the benchmarks, not a package: the configurations and digest are the recorder's
# own functions, so the test computes exactly what the recorded commit computed.
import record_reference_digests as reference  # noqa: E402
import record_updates  # noqa: E402


@pytest.mark.parametrize("name", reference.CASES)
def test_final_networks_match_the_reference_digest(name: str, tmp_path: Path) -> None:
    key = record_updates.digest_key()
    entry = reference.stored().get(key)
    if entry is None:
        pytest.fail(f"no reference digests for {key}: run `{reference.REGENERATE}`", pytrace=False)
    assert name in entry["digests"], f"{key} has no digest for {name}: run `{reference.REGENERATE}`"
    got = reference.final_network_digest(name, tmp_path / "run")
    assert got == entry["digests"][name], f"{name} differs from {entry['commit'][:7]}'s training"
