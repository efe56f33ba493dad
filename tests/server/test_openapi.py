"""The OpenAPI schema: every reference resolves, every route is documented."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI


def _refs(node: Any) -> Iterator[str]:
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "$ref" and isinstance(value, str):
                yield value
            else:
                yield from _refs(value)
    elif isinstance(node, list):
        for item in node:
            yield from _refs(item)


def _resolves(schema: dict[str, Any], ref: str, context: dict[str, Any]) -> bool:
    root = context if ref.startswith("#/$defs/") else schema
    node: Any = root
    for part in ref.removeprefix("#/").split("/"):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def test_schema_references_resolve_and_routes_are_described(app: FastAPI) -> None:
    schema = app.openapi()
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            assert op.get("description"), f"{method.upper()} {path} has no docstring"
            body = op.get("requestBody", {}).get("content", {})
            for media in body.values():
                for ref in _refs(media["schema"]):
                    assert _resolves(schema, ref, media["schema"]), (path, ref)
    for ref in _refs(schema["paths"]):
        if ref.startswith("#/components/"):
            assert _resolves(schema, ref, {}), ref
    upload = schema["paths"]["/api/v1/projects/{project_id}/trajectories"]["post"]
    assert set(upload["requestBody"]["content"]) == {"application/json", "multipart/form-data"}


ERROR_CODES = {"400", "401", "403", "404", "409", "413", "422"}


def test_every_operation_declares_our_error_bodies(app: FastAPI) -> None:
    schema = app.openapi()
    assert "HTTPValidationError" not in schema["components"]["schemas"]
    error = schema["components"]["schemas"]["ErrorBody"]
    assert error["properties"]["detail"] == {"type": "string", "title": "Detail"}
    assert "bad_request" in error["properties"]["error"]["enum"]
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            declared = {c for c in op["responses"] if c in ERROR_CODES}
            assert declared == ERROR_CODES, (method, path, declared)
            for code in ERROR_CODES:
                ref = op["responses"][code]["content"]["application/json"]["schema"]["$ref"]
                assert ref == "#/components/schemas/ErrorBody", (method, path, code)
