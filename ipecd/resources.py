"""Where the files a command needs at run time are: the DBC, the default configuration, the scenarios.

An installed wheel carries them under ipecd/data/ (see pyproject.toml); a source checkout has them at
the top level, where firmware developers and users look for them. Either way there is one copy in git.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_CHECKOUT = _PACKAGE.parent


def _find(packaged: str, checkout: str) -> Path:
    for candidate in (_PACKAGE / "data" / packaged, _CHECKOUT / checkout):
        if candidate.exists():
            return candidate
    raise FileNotFoundError(f"ipecd data file {packaged!r} is missing from the installation")


def dbc_path() -> Path:
    """firmware_proto/ipecd.dbc: the single source of every frame layout."""
    return _find("ipecd.dbc", "firmware_proto/ipecd.dbc")


def default_config_path() -> Path:
    """config/ipecd.yaml: the commented default configuration."""
    return _find("ipecd.yaml", "config/ipecd.yaml")


def scenarios_dir() -> Path:
    """config/scenarios/: the shipped scenarios, by name."""
    return _find("scenarios", "config/scenarios")
