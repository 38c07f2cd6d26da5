"""Loading pauses the cyclic garbage collector and leaves it as it found it."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import pytest
from tourkit import SITE

from scheduler.errors import ValidationError
from scheduler.tour.collector import collector_paused
from scheduler.tour.loader import load_texts
from scheduler.tour.yamlsource import YamlSyntaxError, parse_yaml


@pytest.fixture
def collector_on() -> Iterator[None]:
    was_on = gc.isenabled()
    gc.enable()
    yield
    if not was_on:
        gc.disable()


@pytest.mark.usefixtures("collector_on")
def test_paused_inside_and_on_again_after_an_error() -> None:
    with pytest.raises(RuntimeError), collector_paused():
        assert not gc.isenabled()
        with collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled(), "the inner pause ends without starting it"
        raise RuntimeError
    assert gc.isenabled()


@pytest.mark.usefixtures("collector_on")
def test_a_paused_collector_stays_paused() -> None:
    gc.disable()
    with collector_paused():
        pass
    assert not gc.isenabled()


@pytest.mark.usefixtures("collector_on")
def test_reading_and_loading_leave_it_on() -> None:
    parse_yaml("a: 1\n")
    with pytest.raises(YamlSyntaxError):
        parse_yaml("a: [1\n")
    load_texts({"site.yaml": SITE})
    with pytest.raises(ValidationError):
        load_texts({"site.yaml": SITE, "t.yaml": "tours: 3\n"})
    assert gc.isenabled()
