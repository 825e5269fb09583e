"""How tests/data/schema2_full.h5 and schema2_summary.h5 were made.

Run at commit 412a54a (the last schema 2 writer) from the repository root::

    python tests/data/make_schema2_fixture.py

Each is the small real grid study of tests/helpers.py (``PORT_TEXT``: 8 scenarios, the
first 6 computed with run_scenario and written, 2 pending) at store level ``full`` and
``summary``, with the schema 2 string layout (fixed-length ``status``, ``reason``,
``config_json`` and /runs strings) and float64 ``solver_status``/``solver_iterations``.
tests/test_store_upgrade.py converts them to the current schema.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import write_real_study  # noqa: E402

if __name__ == "__main__":
    here = Path(__file__).parent
    for level in ("full", "summary"):
        write_real_study(here / f"schema2_{level}.h5", level, rows=range(6))
