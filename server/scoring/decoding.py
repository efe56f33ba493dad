"""Decoding ``/score`` bodies to arrays: JSON, ``.npz`` or raw little-endian float32.

JSON is decoded by msgspec with the arrays kept as raw text, which
:func:`~server.trajectories.json_arrays.parse_array` turns into ``ndarray`` without Python
floats. The raw body is the observations then the actions, C order, shaped by the header
``X-Recouple-Shape: T`` (one trajectory) or ``N,T`` (a batch of N equally long ones).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated

import msgspec
import numpy as np

from server.db.models import Project
from server.errors import InvalidInput
from server.trajectories.json_arrays import decode_json, parse_array
from server.trajectories.npz import load_npz

NPZ_TYPES = ("application/x-npz", "application/octet-stream", "application/zip")
FLOAT32_TYPE = "application/x-recouple-float32"
SHAPE_HEADER = "x-recouple-shape"
NPZ_KEYS = ("obs", "actions", "act")
_SHAPE = re.compile(r"^\s*(\d{1,9})\s*(?:,\s*(\d{1,9})\s*)?$")

Text = Annotated[str, msgspec.Meta(max_length=2000)]


class _Trajectory(msgspec.Struct, forbid_unknown_fields=True):
    obs: msgspec.Raw
    actions: msgspec.Raw
    rationale: Text | None = None


class _Body(msgspec.Struct, forbid_unknown_fields=True):
    obs: msgspec.Raw = msgspec.Raw()
    actions: msgspec.Raw = msgspec.Raw()
    trajectories: Annotated[list[_Trajectory], msgspec.Meta(max_length=4096)] | None = None
    rationale: Text | None = None
    task_text: Text | None = None


_DECODER = msgspec.json.Decoder(_Body)


@dataclass(frozen=True)
class Item:
    """One trajectory to score."""

    obs: np.ndarray
    actions: np.ndarray
    rationale: str | None


@dataclass(frozen=True)
class ScoreInput:
    """The trajectories of a request and its body-wide options."""

    items: list[Item]
    rationale: str | None = None
    task_text: str | None = None


def decode(
    content: bytes, headers: Mapping[str, str], project: Project, max_decoded_bytes: int
) -> ScoreInput:
    """The request's trajectories, by its content type (422 naming the field when malformed)."""
    content_type = headers.get("content-type", "")
    if content_type.startswith("application/json"):
        return _from_json(content)
    if content_type.startswith(FLOAT32_TYPE):
        return ScoreInput(_from_float32(content, headers.get(SHAPE_HEADER, ""), project))
    if content_type.startswith(NPZ_TYPES):
        return ScoreInput(_from_npz(content, max_decoded_bytes))
    raise InvalidInput(
        "content-type", f"send application/json, application/x-npz or {FLOAT32_TYPE}"
    )


def _from_json(content: bytes) -> ScoreInput:
    body = decode_json(_DECODER, content)
    return ScoreInput(_json_items(body), body.rationale, body.task_text)


def _given(raw: msgspec.Raw) -> bool:
    return bool(raw) and bytes(raw) != b"null"


def _json_items(body: _Body) -> list[Item]:
    single = _given(body.obs) or _given(body.actions)
    if body.trajectories is not None:
        if single:
            raise InvalidInput("body", "send either obs/actions or trajectories, not both")
        if not body.trajectories:
            raise InvalidInput("trajectories", "must hold at least one trajectory")
        return [
            Item(
                parse_array(t.obs, f"trajectories[{i}].obs"),
                parse_array(t.actions, f"trajectories[{i}].actions"),
                t.rationale,
            )
            for i, t in enumerate(body.trajectories)
        ]
    if not (_given(body.obs) and _given(body.actions)):
        raise InvalidInput("body", "send obs and actions (one trajectory) or trajectories")
    return [Item(parse_array(body.obs, "obs"), parse_array(body.actions, "actions"), None)]


def _from_float32(content: bytes, shape_header: str, project: Project) -> list[Item]:
    match = _SHAPE.match(shape_header)
    if match is None:
        raise InvalidInput(SHAPE_HEADER, "send T (one trajectory) or N,T (a batch)")
    n, steps = (1, int(match[1])) if match[2] is None else (int(match[1]), int(match[2]))
    obs_shape = (n, steps, *project.observation_shape)
    act_shape = (n, steps, project.action_dim)
    split = math.prod(obs_shape) * 4  # Python integers: no overflow for absurd headers
    expected = split + math.prod(act_shape) * 4
    if len(content) != expected:
        raise InvalidInput(
            "body", f"{len(content)} bytes, expected {expected} for shape {n},{steps}"
        )
    obs = np.frombuffer(content, "<f4", count=split // 4).reshape(obs_shape)
    actions = np.frombuffer(content, "<f4", offset=split).reshape(act_shape)
    return [Item(obs[i], actions[i], None) for i in range(n)]


def _from_npz(content: bytes, max_bytes: int) -> list[Item]:
    """``obs`` (T, ...) or (N, T, ...), ``actions`` (or ``act``) to match."""
    arrays = load_npz(content, "body", max_bytes, NPZ_KEYS, strict=False)
    if "act" in arrays and "actions" not in arrays:
        arrays["actions"] = arrays.pop("act")
    for key in ("obs", "actions"):
        if key not in arrays:
            raise InvalidInput(key, "missing from the .npz file")
    obs, actions = arrays["obs"], arrays["actions"]
    if actions.ndim == 2:
        return [Item(obs, actions, None)]
    if actions.ndim != 3 or len(obs) != len(actions):
        raise InvalidInput(
            "actions", f"expected (T, A) or (N, T, A) matching obs, got {actions.shape}"
        )
    return [Item(obs[i], actions[i], None) for i in range(len(actions))]
