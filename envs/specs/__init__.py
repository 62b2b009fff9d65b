"""The scenarios' STL specification files (YAML), one per scenario."""

from pathlib import Path

SPEC_DIR = Path(__file__).parent


def spec_path(scenario: str) -> Path:
    """The spec file of ``scenario`` (e.g. ``traffic_jam``); raises if there is none."""
    path = SPEC_DIR / f"{scenario}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in SPEC_DIR.glob("*.yaml"))
        raise FileNotFoundError(f"no STL spec for scenario {scenario!r}; known: {known}")
    return path
