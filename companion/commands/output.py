"""What the subcommands share: their JSON written to a file, or to stdout with `-`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def write_json(obj: Any, dest: str) -> None:
    text = json.dumps(obj, allow_nan=False)
    if dest == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        Path(dest).write_text(text + "\n")
