"""The agreement check with the authors' agent goes red on every small error (issue 32).

Opt-in, as tests/test_compare_official.py: runs only where PyTorch is importable and
``M2TD3_OFFICIAL_DIR`` names a checkout of akimotolab/M2TD3 (commit a650b10). Each
perturbation of benchmarks/agreement_sensitivity.py (γ + 0.1 %, the target noises, clips, τ and
learning rates ± 10 %, the frequency momentum 1/(T ± 1), ties to the first index; for
SoftM2TD3 the Σ_ω decay) is applied to a copy of our learner, and the update-level check must
fail within ``UPDATES`` updates; the unperturbed pair must pass the same schedule.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("torch")
OFFICIAL = os.environ.get("M2TD3_OFFICIAL_DIR")
if not OFFICIAL or not (Path(OFFICIAL) / "configs").is_dir():
    # The whole module, before the import below (which loads the scenarios): no cost when off.
    pytest.skip(
        "set M2TD3_OFFICIAL_DIR to a checkout of the authors' M2TD3 code", allow_module_level=True
    )

from benchmarks import agreement_sensitivity  # noqa: E402

#: Small enough for a few minutes (each run stops at its first red update), long enough that
#: every perturbation goes red: T_last = 1000 then 3 (episode starts every 4 updates), a
#: worst-case tie before update 4.
UPDATES, EPISODE_EVERY, TIES = 8, 4, (4,)


def settings() -> SimpleNamespace:
    return SimpleNamespace(
        official_dir=Path(OFFICIAL),
        scenario="HalfCheetah-1",
        updates=UPDATES,
        seed=0,
        start_steps=10_000,
        steps=100_000,
        episode_every=EPISODE_EVERY,
        lengths="episodes",
        ties=list(TIES),
        critic_bias=0.0,
    )


CASES = [
    (algorithm, p)
    for algorithm in ("m2td3", "soft-m2td3")
    for p in agreement_sensitivity.PERTURBATIONS
    if algorithm in p.algorithms and (algorithm == "m2td3" or "Σ_ω" in p.name)
]


@pytest.mark.parametrize("algorithm", ["m2td3", "soft-m2td3"])
def test_the_unperturbed_pair_stays_green_on_this_schedule(algorithm):
    row = agreement_sensitivity.run_one(settings(), algorithm, None)
    assert row["first_red"] is None, row["why"]
    assert row["updates"] == UPDATES and row["exact_ties"] == len(TIES)  # the tie-break tested


@pytest.mark.parametrize(
    ("algorithm", "perturbation"), CASES, ids=[f"{a}: {p.name}" for a, p in CASES]
)
def test_every_perturbation_goes_red(algorithm, perturbation):
    row = agreement_sensitivity.run_one(settings(), algorithm, perturbation)
    assert row["first_red"] is not None, f"{perturbation.name}: green through {UPDATES} updates"
