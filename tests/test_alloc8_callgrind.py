"""alloc8 vs DAQP in instructions (valgrind callgrind: independent of the machine's load),
the issue-17 goal as a regression check: the alloc8 package step costs at most half of
DAQP warm with its data formed in C, on the `optctl bench peers` instances."""

import re
import shutil

import pytest

pytest.importorskip("daqp")
if shutil.which("valgrind") is None or shutil.which("gcc") is None or shutil.which("make") is None:
    pytest.skip("needs valgrind, gcc and make", allow_module_level=True)


def test_alloc8_step_at_most_half_of_daqp_warm_instructions():
    from optctl.bench.alloc import callgrind_counts

    c = callgrind_counts(samples=300, seed=0)
    if c is None:
        pytest.skip("DAQP 0.11 function pointers not available")
    assert c["daqp_warm"] > 5000 and c["alloc8_step"] > 1000  # both sides were found and ran
    assert c["ratio"] <= 0.5, c
    m = re.search(r"fails (\d+) max_du (\S+)", c["child"])
    assert m and int(m.group(1)) == 0 and float(m.group(2)) < 1e-6  # [N]: same commands under valgrind
