"""``recouple worker`` and ``recouple simulate`` are registered and parse their options."""

from __future__ import annotations

from unittest import mock

import pytest

from recouple.cli import build_parser


def test_the_worker_command_starts_celery_with_its_options() -> None:
    args = build_parser().parse_args(["worker", "--pool", "solo", "--concurrency", "2"])
    with mock.patch("worker.celery_app.app.worker_main") as worker_main:
        assert args.handler(args) == 0
    argv = worker_main.call_args.args[0]
    assert argv[0] == "worker" and "--pool=solo" in argv and "--concurrency=2" in argv


def test_simulate_refuses_to_start_without_an_admin_token(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = build_parser().parse_args(["simulate", "--pairs", "10", "--annotators", "2"])
    assert (args.pairs, args.annotators) == (10, 2)
    args.admin_token = None
    assert args.handler(args) == 2
    assert "RECOUPLE_ADMIN_TOKEN" in capsys.readouterr().err
