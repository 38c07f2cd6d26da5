"""A site change applied while the engine runs: a bus moved to another port, an address
changed, a bus added or removed, taken live on the fake clock; and a change the
engine cannot take said once, with every other change still taken."""

from __future__ import annotations

import pytest

from scheduler.engine.testing import SITE, Rig, ScriptedLease
from scheduler.errors import EngineError
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Stop
from scheduler.sim.line import SimLine

# WALK on gate (transit 2 s), in rig seconds: goto 2 at 10, goto 3 at 22, wash 34-39,
# goto 4 at 39
from .test_engine import T0, WALK


def rig() -> Rig:
    return Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0)


def heard(line: SimLine, address: int, since: float, r: Rig) -> list[tuple[float, Command]]:
    return [
        (round(x.at - r.mono0, 3), x.command)
        for x in line.received
        if x.address == address and x.command is not None and x.at - r.mono0 >= since
    ]


def change_site(r: Rig, old: str, new: str) -> None:
    text = r.source.texts["site.yaml"]
    assert old in text
    r.source.change("site.yaml", text.replace(old, new))


def test_a_bus_moved_to_another_port_stops_on_the_old_line_and_goes_on_on_the_new() -> None:
    r = rig()
    r.run(36)  # the wash is on (34-39 s)
    assert r.line.state(1).relay_on(3)
    other = SimLine.named(f"{r.name}-new", clock=r.clock)
    change_site(r, f"sim://{r.name}", f"sim://{r.name}-new")
    reloaded = r.clock.monotonic() - r.mono0
    r.engine.reload()
    r.run(10)
    old = heard(r.line, 1, reloaded, r)
    assert AuxOff(3) in [c for _, c in old], "the wash went OFF on the old line"
    assert not r.line.state(1).relay_on(3)
    assert all(t < reloaded + 1 for t, _ in old), "nothing more on the old line"
    new = [c for _, c in heard(other, 1, reloaded, r)]
    assert new[:1] == [Stop()], "the new line made safe first"
    assert GotoPreset(2) in new or GotoPreset(4) in new, "and the walk goes on there"
    assert AuxOn(3) not in new, "never the rest of a wash step on the new line"
    status = r.status()
    assert [b["port"] for b in status["buses"]] == [f"sim://{r.name}-new"]
    assert status["faults"] == []


def test_an_address_changed_is_driven_at_the_new_address() -> None:
    r = Rig({"site.yaml": SITE, "walk.yaml": WALK.replace("[gate]", "[quay]")}, T0)
    r.run(15)
    change_site(r, "quay: {address: 2,", "quay: {address: 3,")
    changed = r.clock.monotonic() - r.mono0
    r.engine.reload()
    r.run(30)
    assert [c for _, c in heard(r.line, 2, changed + 1, r)] == [], "the old address is left"
    at_three = [c for _, c in heard(r.line, 3, changed, r)]
    assert at_three[:1] == [Stop()] and any(isinstance(c, GotoPreset) for c in at_three)


def test_a_change_the_engine_cannot_take_is_said_once_and_later_changes_are_taken(
    caplog: pytest.LogCaptureFixture,
) -> None:
    r = rig()
    r.engine._leases = {"main": ScriptedLease()}  # type: ignore[assignment]
    r.engine.buses["main"].lease = ScriptedLease()  # type: ignore[assignment]
    r.run(1)
    change_site(r, f"sim://{r.name}", "sim://elsewhere")
    with caplog.at_level("ERROR"):
        r.engine.poll()
        r.engine.poll()
        r.engine.poll()
    errors = [m for m in caplog.messages if "restart the engine" in m]
    assert len(errors) == 1, errors
    assert any("bus main changed" in f or "restart" in f for f in r.status()["faults"])
    with pytest.raises(EngineError, match="restart the engine to drive the new lines"):
        r.engine.reload()
    change_site(r, "sim://elsewhere", f"sim://{r.name}")  # put back, and a tour changed
    r.source.change("walk.yaml", WALK.replace("goto: 4", "goto: 5"))
    r.engine.poll()
    assert r.status()["faults"] == []
    assert r.engine.bundle.tours["walk"].steps[-1].label() == "goto 5"
