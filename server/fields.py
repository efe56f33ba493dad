"""Field types shared by request schemas: numbers as JSON Schema reads them, storable text."""

from __future__ import annotations

import uuid
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field, Strict, TypeAdapter, ValidationError

# The largest value an INTEGER column holds on PostgreSQL (and the bound of path numbers).
MAX_INT32 = 2**31 - 1


def _json_integer(value: Any) -> Any:
    """Refuse booleans and strings; read an integral float (``3.0``) as the integer it is."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError("must be an integer")
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


# JSON Schema's "integer" and "number" (bounds of list items go before JSON_INTEGER, or the
# schema shows them as unknown "ge"/"le" keys): ``"seed": false`` and ``"seed": "3"`` are refused
# instead of read as 0 and 3, as pydantic's lax mode would.
JSON_INTEGER = BeforeValidator(_json_integer)
Integer = Annotated[int, JSON_INTEGER]
Number = Annotated[float, Strict()]


def storable_text(value: str) -> str:
    """Text every database stores: PostgreSQL refuses NUL, and UTF-8 has no lone surrogates."""
    if "\x00" in value:
        raise ValueError("must not contain NUL characters")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise ValueError("must be valid Unicode (no unpaired surrogates)") from exc
    return value


def _storable_json(value: Any) -> Any:
    """Every key and string inside a JSON value is storable text."""
    if isinstance(value, str):
        return storable_text(value)
    if isinstance(value, dict):
        return {storable_text(k): _storable_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_storable_json(v) for v in value]
    return value


# "No NUL" is stated in the schema, so that a generated client never sends one; the validator
# checks it (and unpaired surrogates, which JSON can carry as escapes) with a message that says so.
NO_NUL = "^[^\\x00]*$"
"""A JSON Schema pattern for text without NUL (PostgreSQL cannot store or compare it)."""
Text = Annotated[str, AfterValidator(storable_text), Field(json_schema_extra={"pattern": NO_NUL})]
JsonObject = Annotated[dict[str, Any], AfterValidator(_storable_json)]


_UUID_ADAPTER = TypeAdapter(uuid.UUID)


def path_uuid(text: str) -> uuid.UUID | None:
    """``text`` as FastAPI reads a ``uuid.UUID`` path parameter, or None where it answers 422.

    pydantic is stricter than ``uuid.UUID(text)``, which takes dashes anywhere among 32 hex
    digits: a fast path below FastAPI must not answer what the route refuses.
    """
    try:
        return _UUID_ADAPTER.validate_python(text)
    except ValidationError:
        return None
