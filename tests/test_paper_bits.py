"""The 8 paper scenarios stay bit-identical through every change: each result array,
the status, the diverged step and every metric but the wall time are hashed and compared
with tests/data/paper_hashes.json, written once from the engine before the v0.3 changes.

Regenerate only on purpose (a change that is meant to move the paper's results):
``python tests/test_paper_bits.py --write``.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

HASHES = Path(__file__).parent / "data" / "paper_hashes.json"


def result_digest(res) -> dict[str, str]:
    """sha256 (16 hex) of every array (dtype, shape and bytes), the status and the metrics."""
    out = {}
    for name in sorted(res.arrays):
        a = np.ascontiguousarray(res.arrays[name])
        h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
        out[name] = h.hexdigest()[:16]
    metrics = {k: v for k, v in res.metrics.items() if k != "wall_time_s"}
    h = hashlib.sha256(repr((res.status, res.reason, res.diverged_step)).encode())
    h.update(np.array([metrics[k] for k in sorted(metrics)], dtype=float).tobytes())
    h.update(repr(sorted(metrics)).encode())
    out["status_and_metrics"] = h.hexdigest()[:16]
    return out


def paper_digests() -> dict[str, dict[str, str]]:
    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario

    return {name: result_digest(run_scenario(paper_scenario(name)))
            for name in PAPER_SCENARIOS}


@pytest.fixture(scope="module")
def digests():
    return paper_digests()


def test_the_paper_scenarios_are_bit_identical(digests):
    want = json.loads(HASHES.read_text())
    assert sorted(digests) == sorted(want)
    for name in want:
        moved = sorted(k for k in want[name] if digests[name].get(k) != want[name][k])
        extra = sorted(set(digests[name]) - set(want[name]))
        assert not moved and not extra, f"{name}: changed {moved}, new {extra}"


def test_the_digest_sees_a_one_ulp_change(digests):
    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.engine.presets import paper_scenario

    res = run_scenario(paper_scenario("slow-strict-soft"))
    assert result_digest(res) == digests["slow-strict-soft"]
    x = res.arrays["x_realized"]
    x[len(x) // 2] = np.nextafter(x[len(x) // 2], np.inf)
    assert result_digest(res)["x_realized"] != digests["slow-strict-soft"]["x_realized"]


if __name__ == "__main__" and "--write" in sys.argv:
    HASHES.write_text(json.dumps(paper_digests(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {HASHES}")
