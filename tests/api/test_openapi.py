"""The API against its own OpenAPI document: schemathesis, in-process (ASGI), on a fake.

Every generated request (within the document, and outside it) gets an answer below
500 that matches what the document says of its code, content type, headers and
schema, and a request outside the document is refused. Not checked: that every
request within the document is accepted (a document cannot hold the command words'
grammar or the durations': "fly left" is a string, and refused).
"""

from __future__ import annotations

import asyncio

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from scheduler.api.app import build_app
from scheduler.api.share import StatusShare
from scheduler.engine.control import encode
from scheduler.testing import FakeClock

from .fakes import FullEngine

_engine = FullEngine()
_app = build_app(
    _engine,
    StatusShare(_engine.status, encode, FakeClock(), 0.2),
    token=None,
    stopping=asyncio.Event(),
)
# /live streams until the server stops: it has its own tests (test_live.py).
schema = schemathesis.openapi.from_asgi("/openapi.json", _app).exclude(path="/live")


@schema.parametrize()
@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_answer_is_below_500_and_as_documented(case: schemathesis.Case) -> None:
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
