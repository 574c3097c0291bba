"""Seeds derived from a tuple of parts, the same in every process.

Python's ``hash()`` of a string is salted per process (PYTHONHASHSEED), so seeds made from it
differ between two runs of the same config. ``derive_seed`` hashes a canonical JSON form.
"""

from __future__ import annotations

import hashlib
import json


def derive_seed(*parts: int | str | float) -> int:
    """A 62-bit seed determined by ``parts`` alone (ints, strings, floats)."""
    text = json.dumps(list(parts), separators=(",", ":"))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") >> 2
