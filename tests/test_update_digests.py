"""Every learner computes what it computed when its digests were recorded, bit for bit (issue 29).

benchmarks/record_updates.py built every off-policy learner × preset (``paper``,
``official-code``) and RARL-TRPO's two TRPO learners on a tiny spec, applied 50 updates on fixed
mini-batches with episode starts between them, and stored the sha256 of every leaf of the final
state, of every metric over the 50 updates and of the rest of the ``Algorithm`` record in
tests/data/update_digests.json, at commit 7f21dbb (before the rewrite of issue 29; the
algorithms as at d333b3d). This reruns that computation and compares every digest.

It runs as its own process so that JAX's persistent compilation cache (kept in pytest's cache
folder) serves only it: a rerun then compiles only the programs that changed, ~30 s instead of
~2 minutes on one core. The cache returns a program's own compiled form, so the check is as
strict with it as without (``python benchmarks/record_updates.py`` runs it without).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from helpers import no_digests_for_this_platform

from benchmarks import record_updates

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_every_learner_reproduces_its_recorded_digests(request, tmp_path_factory):
    key = record_updates.digest_key()
    entry = record_updates.stored().get(key)
    if entry is None:
        # Bit-level results belong to one JAX build and processor: skip with how to record this
        # platform's entry, or fail under CI, where the check must not silently go (issue 42).
        no_digests_for_this_platform("update", key)
    assert sorted(entry) == sorted(record_updates.cases()), "a learner without digests"
    cache = getattr(request.config, "cache", None)
    folder = (
        cache.mkdir("jax-compilation-cache")
        if cache is not None
        else tmp_path_factory.mktemp("jax-compilation-cache")
    )
    out = subprocess.run(
        [sys.executable, str(BENCHMARKS / "record_updates.py"), "--cache-dir", str(folder)],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, **record_updates.THREADS_ENV},
    )
    lines = out.stdout.splitlines()
    assert out.returncode == 0, "\n".join([*(x for x in lines if "identical" not in x), out.stderr])
    assert len([x for x in lines if x.endswith(": identical")]) == len(entry)
