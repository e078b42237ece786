"""docs/tutorial.md runs as written: every fenced code block, top to bottom.

``toml file=NAME`` blocks are written to ``NAME``; ``console`` blocks run each ``$ ``
line in a shell (non-zero exit fails the test); ``python`` blocks run in one
namespace. All in an empty temporary folder, so the page is checked the way a new
user meets it (the compile cache is the usual ``$OPTCTL_CACHE_DIR``).

A ``console requires=EXPERIMENT`` block needs ``optctl run EXPERIMENT --rig``: while
that experiment does not take a rig (``rig_legs is None``) the block is not run and the
test ends as an *expected failure* naming it (visible in the test report), after every
other block has run; once the experiment takes a rig the block runs like any other.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```\s*$", re.S | re.M)


def blocks(text: str) -> list[tuple[str, dict[str, str], str]]:
    """``(language, {key: value}, body)`` of every fenced block, in order."""
    out = []
    for m in FENCE.finditer(text):
        info = m.group(1).split()
        lang = info[0] if info else ""
        opts = dict(kv.split("=", 1) for kv in info[1:] if "=" in kv)
        out.append((lang, opts, m.group(2)))
    return out


def test_block_parser():
    text = "a\n```toml file=x.toml\nk = 1\n```\n```console\n$ true\n```\n```python\nx = 1\n```\n"
    assert blocks(text) == [("toml", {"file": "x.toml"}, "k = 1\n"), ("console", {}, "$ true\n"),
                            ("python", {}, "x = 1\n")]


def test_every_block_is_runnable():
    kinds = {(lang, "file" in opts) for lang, opts, _ in blocks(DOC.read_text())}
    # only the kinds this test executes (a block of another language would go unchecked)
    assert kinds <= {("toml", True), ("console", False), ("python", False)}, kinds
    for lang, opts, _ in blocks(DOC.read_text()):
        assert set(opts) <= {"file", "requires"}, opts
    assert ("python", False) in kinds and ("console", False) in kinds


def test_tutorial_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    ns: dict = {"__name__": "__tutorial__"}
    pending = []
    for i, (lang, opts, body) in enumerate(blocks(DOC.read_text())):
        if lang == "toml":
            (tmp_path / opts["file"]).write_text(body)
        elif lang == "console" and "requires" in opts and not _takes_rig(opts["requires"]):
            pending.append(f"block {i} needs `optctl run {opts['requires']} --rig` (not yet accepted)")
        elif lang == "console":
            for line in body.splitlines():
                if not line.startswith("$ "):
                    continue
                cmd = line[2:]
                p = subprocess.run(cmd, shell=True, cwd=tmp_path, env=env, capture_output=True, text=True,
                                   timeout=600)
                assert p.returncode == 0, f"block {i}: `{cmd}` exited {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
        elif lang == "python":
            try:
                exec(compile(body, f"{DOC.name}[block {i}]", "exec"), ns)
            except Exception as exc:  # noqa: BLE001 - report which block failed
                pytest.fail(f"block {i} raised {type(exc).__name__}: {exc}")
    assert (tmp_path / "my_cascade" / "Makefile").exists()
    if pending:
        pytest.xfail("; ".join(pending))


def _takes_rig(experiment: str) -> bool:
    from optctl.runner import resolve_experiment

    return getattr(resolve_experiment(experiment), "rig_legs", None) is not None
