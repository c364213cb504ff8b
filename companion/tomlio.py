"""Reading one TOML file with errors that name it (configs, scenarios, airframes, bridge configs)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any


def read_toml(path: str | Path, error: type[ValueError], what: str = "file") -> dict[str, Any]:
    """The parsed file; a missing file or bad TOML raises `error` naming the file."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML: {e}") from None
