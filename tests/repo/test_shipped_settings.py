"""Every settings file cotrans ships loads, through the one settings loader, to the values recorded in
``tests/support/shipped_settings.json`` (recorded before the loaders became one, issue 26): the controller
profiles, the plant profiles, the scenarios, the bridge's ``site.toml`` and ``deploy/controller.toml``.

A deliberate change to a shipped file changes its record too: ``.venv/bin/python tests/repo/test_shipped_settings.py``
rewrites it, and the diff shows what moved.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Callable

import pytest

ROOT = Path(__file__).resolve().parents[2]
RECORD = ROOT / "tests" / "support" / "shipped_settings.json"


def _loaders() -> dict[str, Callable[[Path], Any]]:
    """Each shipped file (path from the repository's root) → how cotrans loads it."""
    from bridge.site_config import SiteConfig
    from contract.settings import load_toml
    from controller.config import PROFILES_DIR, load_config
    from controller.loop import LoopConfig
    from sim_backend.world.physics import PLANTS_DIR, load_plant
    from sim_backend.world.scenario import SCENARIO_DIR, load_scenario

    files: dict[str, Callable[[Path], Any]] = {}
    for directory, load in ((PROFILES_DIR, load_config), (PLANTS_DIR, load_plant), (SCENARIO_DIR, load_scenario)):
        files.update({str(p.relative_to(ROOT)): load for p in sorted(directory.glob("*.toml"))})
    files["site.toml"] = lambda p: load_toml(SiteConfig, p)
    files["deploy/controller.toml"] = lambda p: load_toml(LoopConfig, p)
    return files


def _plain(obj: Any) -> Any:
    """A loaded settings value as JSON: tables as objects (fields left at None omitted), tuples as arrays."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if getattr(obj, f.name) is not None}
    if isinstance(obj, (tuple, list)):
        return [_plain(x) for x in obj]
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    return obj


def _loaded() -> dict[str, Any]:
    return {name: _plain(load(ROOT / name)) for name, load in _loaders().items()}


def test_every_shipped_settings_file_is_recorded() -> None:
    assert sorted(_loaders()) == sorted(json.loads(RECORD.read_text(encoding="utf-8")))


@pytest.mark.parametrize("name", sorted(json.loads(RECORD.read_text(encoding="utf-8"))))
def test_a_shipped_settings_file_loads_to_exactly_its_recorded_values(name: str) -> None:
    record = json.loads(RECORD.read_text(encoding="utf-8"))[name]
    loaded = json.loads(json.dumps(_plain(_loaders()[name](ROOT / name))))  # floats compared by their exact repr
    assert loaded == record
    assert json.dumps(loaded, sort_keys=True) == json.dumps(record, sort_keys=True)  # 1 and 1.0 told apart


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    RECORD.write_text(json.dumps(_loaded(), indent=1, sort_keys=True, ensure_ascii=False) + "\n", encoding="utf-8")
