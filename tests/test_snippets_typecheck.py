"""The documented snippets type-check (docs/api.md promises typed calls): mypy ``--strict`` over
the python blocks of README.md and docs/api.md, as a user's checker sees them.

docs/api.md is a notebook (tests/test_api.py runs its cells in one namespace), so its blocks
are one module; each README block is a module of its own. Every block sits at its own line of
the doc, so an error reads ``docs/api.md:NN``. A negative case, the doc's first ``train`` call
with ``seed="0"``, must fail in the same mypy run: the check is strict enough to catch it.

One mypy invocation over all the modules, its cache under the temporary folder (a first run
analyses numpy, JAX and Gymnasium's types, about a minute on two cores; later runs take
seconds). Skipped unless mypy is installed (the ``dev`` extra has it).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from test_api import ROOT, python_blocks

mypy = pytest.importorskip("mypy.version", reason="mypy is in the dev extra")

DOCS = {"README": ROOT / "README.md", "api_md": ROOT / "docs" / "api.md"}
#: The negative case: the doc's own call, with the seed as a string.
GOOD_SEED, BAD_SEED = "    seed=0,\n", '    seed="0",\n'
CONFIG = """\
[mypy]
strict = True
follow_imports = silent
show_error_codes = True
show_column_numbers = False
pretty = False
"""


def at_doc_lines(text: str, blocks: list[str]) -> str:
    """``blocks`` (fenced blocks of ``text``) as one module, each at its own lines of ``text``
    (everything else blank), so the checker's line numbers are the doc's."""
    lines = [""] * (text.count("\n") + 1)
    start = 0
    for block in blocks:
        fence = "```python\n" + block
        offset = text.index(fence, start)
        first = text.count("\n", 0, offset) + 1  # the block's first line, 0-based
        body = block.splitlines()
        lines[first : first + len(body)] = body
        start = offset + len(fence)
    return "\n".join(lines) + "\n"


def snippet_modules() -> dict[str, tuple[Path, str]]:
    """Module name -> (the doc it comes from, its source)."""
    modules = {}
    readme = DOCS["README"].read_text()
    for i, block in enumerate(python_blocks(readme)):
        modules[f"snippet_README_{i}"] = (DOCS["README"], at_doc_lines(readme, [block]))
    api = DOCS["api_md"].read_text()
    api_blocks = python_blocks(api)
    modules["snippet_api_md"] = (DOCS["api_md"], at_doc_lines(api, api_blocks))
    train_block = next(b for b in api_blocks if "m2td3.train(" in b and GOOD_SEED in b)
    assert train_block.count(GOOD_SEED) == 1
    negative = at_doc_lines(api, [train_block]).replace(GOOD_SEED, BAD_SEED)
    modules["snippet_negative_seed"] = (DOCS["api_md"], negative)
    return modules


def cache_dir() -> Path:
    uid = getattr(os, "getuid", lambda: "user")()
    return Path(tempfile.gettempdir()) / f"m2td3-mypy-cache-{uid}-{mypy.__version__}"


@pytest.mark.long
def test_readme_and_api_snippets_pass_mypy_strict_and_a_wrong_seed_fails(tmp_path):
    modules = snippet_modules()
    assert len(modules) >= 4  # README's blocks, the api.md notebook, the negative case
    for name, (_, source) in modules.items():
        (tmp_path / f"{name}.py").write_text(source)
    (tmp_path / "mypy.ini").write_text(CONFIG)
    command = [
        sys.executable, "-m", "mypy", "--config-file", "mypy.ini",
        "--cache-dir", str(cache_dir()), *(f"{name}.py" for name in modules),
    ]  # fmt: skip
    out = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode in (0, 1), out.stdout + out.stderr  # 2: mypy itself failed
    errors: dict[str, list[str]] = {name: [] for name in modules}
    for line in out.stdout.splitlines():
        match = re.match(r"(\w+)\.py:(\d+): error: (.*)", line)
        if match:
            name, number, message = match.groups()
            doc = modules[name][0].relative_to(ROOT)
            errors[name].append(f"{doc}:{number}: {message}")
    negative = errors.pop("snippet_negative_seed")
    assert not any(errors.values()), "\n".join(e for found in errors.values() for e in found)
    bad_line = modules["snippet_negative_seed"][1].splitlines().index(BAD_SEED.rstrip("\n"))
    assert negative and all('"train"' in e for e in negative), out.stdout
    # mypy names the call's first line; the wrong seed is a few lines below it, in that call
    assert all(0 <= bad_line + 1 - int(e.split(":")[1]) < 10 for e in negative), negative
