"""Field types shared by request schemas: numbers that refuse booleans, 32-bit bounds."""

from __future__ import annotations

from typing import Annotated

from pydantic import Strict

# The largest value an INTEGER column holds on PostgreSQL (and the bound of path numbers).
MAX_INT32 = 2**31 - 1

# JSON booleans are not numbers: ``"seed": false`` is refused instead of read as 0.
Integer = Annotated[int, Strict()]
Number = Annotated[float, Strict()]
