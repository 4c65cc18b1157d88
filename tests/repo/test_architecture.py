"""The layer order of docs/architecture.md holds: ``lint-imports`` checks the contracts in
pyproject.toml (no import runs back up a layer; the control law and the codecs never touch
transport), and no module of the project is longer than the house allows."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 700
"""About the most a module may hold and still be read in one sitting (docs/architecture.md)."""
OVER_TODAY: set[str] = set()
"""The modules still over it; the architecture notes say why and what splits them. A module joins
this set only by a decision written there, and leaves it when it is split."""


def test_the_import_contracts_hold() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(lint)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]["contracts"]
    assert f"Contracts: {len(contracts)} kept, 0 broken." in out.stdout, out.stdout[-2000:]


def test_no_module_grows_past_the_size_the_house_allows() -> None:
    long = {str(p.relative_to(ROOT)) for pkg in ("contract", "drivers", "controller", "bridge", "sim_backend", "cotrans")
            for p in (ROOT / pkg).rglob("*.py") if len(p.read_text(encoding="utf-8").splitlines()) > MAX_LINES}
    assert long <= OVER_TODAY, f"over {MAX_LINES} lines: {sorted(long - OVER_TODAY)}"
    assert long == OVER_TODAY, f"split since, take them off OVER_TODAY: {sorted(OVER_TODAY - long)}"


def test_no_production_module_imports_a_test_oracle() -> None:
    """The oracles (``tests/support/oracle/``) are for tests and benchmarks only: the one implementation of
    the law is :mod:`controller.law`."""
    found = [str(p.relative_to(ROOT)) for pkg in ("contract", "drivers", "controller", "bridge", "sim_backend", "cotrans")
             for p in (ROOT / pkg).rglob("*.py")
             if any(line.lstrip().startswith(("from oracle", "import oracle", "from tests", "import tests"))
                    for line in p.read_text(encoding="utf-8").splitlines())]
    assert found == []
