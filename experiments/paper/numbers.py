"""The paper's reward accuracies (docs/benchmarks.md §5), keyed like our result cells.

``PAPER[table][method][(setting, split, task)] = accuracy`` (mean of the paper's 3 seeds).
Ablation cells are means over tasks, keyed with task ``"mean"``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

Cell = tuple[str, str, str]
Table = dict[str, dict[Cell, float]]


def _cells(setting: str, split: str, tasks: Sequence[str], values: Sequence[float]) -> dict:
    return {(setting, split, t): v for t, v in zip(tasks, values, strict=True)}


def _maniskill() -> Table:
    two, four = ("pick", "place"), ("pick", "push", "place", "pull")
    rows = {
        "bt": (
            [0.980, 1.000],
            [0.540, 0.830],
            [0.980, 1.0, 1.0, 1.0],
            [0.540, 0.987, 0.830, 0.867],
        ),
        "bt-multi": (
            [0.953, 1.0],
            [0.600, 0.820],
            [0.987, 1.0, 1.0, 1.0],
            [0.707, 1.0, 0.840, 0.907],
        ),
        "rfp": (
            [0.940, 1.0],
            [0.620, 0.800],
            [0.993, 0.980, 1.0, 0.700],
            [0.700, 0.980, 0.807, 0.913],
        ),
        "recouple-ec": (
            [0.993, 1.0],
            [0.820, 0.940],
            [1.0, 1.0, 1.0, 1.0],
            [0.773, 1.0, 0.880, 0.860],
        ),
        "recouple-ic": (
            [0.967, 1.0],
            [0.633, 0.807],
            [0.993, 0.987, 0.993, 0.993],
            [0.600, 1.0, 0.807, 0.867],
        ),
    }
    return {
        m: {
            **_cells("2-task", "id", two, a),
            **_cells("2-task", "ood", two, b),
            **_cells("4-task", "id", four, c),
            **_cells("4-task", "ood", four, d),
        }
        for m, (a, b, c, d) in rows.items()
    }


def _metaworld() -> Table:
    tasks = ("push", "push-wall", "pick-place-wall", "pick-place")
    rows = {
        "bt-multi": [0.873, 0.893, 0.577, 0.547],
        "rfp": [0.870, 0.900, 0.647, 0.553],
        "recouple-ec": [0.863, 0.843, 0.650, 0.663],
        "recouple-ic": [0.893, 0.823, 0.657, 0.627],
    }
    return {m: _cells("", "val", tasks, v) for m, v in rows.items()}


def _ablation() -> Table:
    rows = {
        "recouple-ec": (0.995, 0.872, 1.000, 0.878),
        "no-consistency": (0.980, 0.726, 0.977, 0.745),
        "no-consistency-no-ratio": (0.987, 0.727, 0.990, 0.730),
    }
    return {
        m: {
            ("2-task", "id", "mean"): a,
            ("2-task", "ood", "mean"): b,
            ("4-task", "id", "mean"): c,
            ("4-task", "ood", "mean"): d,
        }
        for m, (a, b, c, d) in rows.items()
    }


def _by_setting(rows: Mapping[str, Mapping[str, Sequence[float]]], tasks: Sequence[str]) -> Table:
    return {
        m: {
            k: v
            for setting, vals in by.items()
            for k, v in _cells(setting, "ood", tasks, vals).items()
        }
        for m, by in rows.items()
    }


PICK_PLACE = ("pick", "place")
PAPER: dict[str, Table] = {
    "maniskill": _maniskill(),
    "metaworld": _metaworld(),
    "ablation": _ablation(),
    "diversity": _by_setting(
        {
            "recouple-ec": {"original": [0.820, 0.940], "diversified": [0.867, 0.967]},
            "recouple-ic": {"original": [0.633, 0.807], "diversified": [0.620, 0.820]},
            "bt": {"original": [0.540, 0.830]},
        },
        PICK_PLACE,
    ),
    "sparse": _by_setting(
        {
            "recouple-ec": {"25%": [0.783, 0.940], "50%": [0.767, 0.947], "100%": [0.820, 0.940]},
            "recouple-ic": {"25%": [0.673, 0.807], "50%": [0.660, 0.847], "100%": [0.633, 0.807]},
        },
        PICK_PLACE,
    ),
    "scaling": {
        m: {
            (str(n), "ood", task): v
            for task, vals in zip(PICK_PLACE, per_task, strict=True)
            for n, v in zip((200, 500, 1000, 2000), vals, strict=True)
        }
        for m, per_task in {
            "bt-multi": ([0.573, 0.627, 0.600, 0.693], [0.667, 0.760, 0.820, 0.767]),
            "rfp": ([0.540, 0.613, 0.620, 0.760], [0.733, 0.720, 0.800, 0.760]),
            "recouple-ec": ([0.733, 0.820, 0.820, 0.913], [0.747, 0.847, 0.940, 0.920]),
            "recouple-ic": ([0.547, 0.580, 0.633, 0.793], [0.773, 0.793, 0.807, 0.807]),
        }.items()
    },
    "maniskill-image": {
        m: {
            **_cells("2-task", "ood", ("pick", "push"), a),
            **_cells("4-task", "ood", ("pick", "push", "place", "pull"), b),
        }
        for m, (a, b) in {
            "bt": ([0.167, 0.610], [0.167, 0.610, 0.460, 0.053]),
            "bt-multi": ([0.167, 0.673], [0.533, 0.867, 0.833, 0.587]),
            "rfp": ([0.290, 0.813], [0.807, 0.967, 0.947, 0.833]),
            "recouple-ec": ([0.707, 0.987], [0.960, 1.000, 1.000, 0.980]),
            "recouple-ic": ([0.433, 0.927], [0.960, 1.000, 0.993, 0.987]),
        }.items()
    },
    "metaworld-visual": {
        m: _cells("", "ood", ("push", "push-wall"), v)
        for m, v in {
            "bt": [0.233, 0.113],
            "bt-multi": [0.367, 0.227],
            "recouple-ec": [0.713, 0.760],
            "recouple-ic": [0.793, 0.900],
        }.items()
    },
}
