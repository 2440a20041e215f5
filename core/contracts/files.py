"""Reading the JSON files that users and other tools hand recon, with one set of messages: each
names the file and what was wrong with it, and each is a :class:`DataError` (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

from .errors import DataError


def read_json(path: Path, expected: type = dict, what: str = "a JSON object", missing: Optional[str] = None,
              label: str = "") -> Any:
    """The JSON value in ``path``, which must be an ``expected`` (described to the user as ``what``).

    ``missing``: the message where the file does not exist (default: that it does not); ``label``
    opens every message (e.g. ``"sample 0007: "``)."""
    path = Path(path)
    try:
        value = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise DataError(label + (missing or f"{path} does not exist; expected {what}")) from e
    except OSError as e:
        raise DataError(f"{label}cannot read {path}: {e.strerror or e}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"{label}{path} is not valid JSON ({e}); expected {what}") from e
    if not isinstance(value, expected):
        raise DataError(f"{label}{path} holds a {type(value).__name__}; expected {what}")
    return value
