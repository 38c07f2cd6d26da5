"""The site tree (sites, buses, cameras) derived from a stored site document.

The site document (``Site.model_dump(mode="json")``) is the truth; these rows are
rebuilt from it in the same transaction whenever it is written, so queries and
foreign keys can see buses and cameras without parsing JSON. Shape relied on::

    {name, timezone, location: {latitude, longitude, ...},
     buses: {NAME: {port, ...}}, cameras: {NAME: {address, bus, ...}}}
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import delete, exc, select
from sqlalchemy.orm import Session

from scheduler.errors import StoreError
from scheduler.store.db import first_line
from scheduler.store.models import BusRow, CameraRow, SiteRow
from scheduler.store.records import CameraInfo, DefinitionLike


def sync_site(session: Session, definition_id: int, site: DefinitionLike) -> None:
    """Replace the rows derived from site definition ``definition_id``."""
    owned = select(SiteRow.id).where(SiteRow.definition_id == definition_id)
    session.execute(delete(CameraRow).where(CameraRow.site_id.in_(owned)))
    session.execute(delete(BusRow).where(BusRow.site_id.in_(owned)))
    session.execute(delete(SiteRow).where(SiteRow.definition_id == definition_id))
    document = site.document
    location: dict[str, Any] = document.get("location") or {}
    row = SiteRow(
        definition_id=definition_id,
        name=site.name,
        timezone=document.get("timezone"),
        latitude=location.get("latitude"),
        longitude=location.get("longitude"),
    )
    buses: dict[str, Any] = document.get("buses") or {}
    by_name: dict[str, BusRow] = {}
    for bus_name, bus in buses.items():
        by_name[bus_name] = BusRow(name=bus_name, port=bus.get("port"), document=bus)
        row.buses.append(by_name[bus_name])
    cameras: dict[str, Any] = document.get("cameras") or {}
    for camera_name, camera in cameras.items():
        named: str | None = camera.get("bus")
        bus_name = named or (next(iter(buses)) if len(buses) == 1 else "")
        if bus_name not in by_name:
            raise StoreError(f"site {site.name}: camera {camera_name} is on no known bus")
        by_name[bus_name].cameras.append(
            CameraRow(site=row, name=camera_name, address=camera["address"], document=camera)
        )
    session.add(row)
    try:
        session.flush()
    except exc.IntegrityError as err:
        raise StoreError(f"site {site.name}: buses and cameras clash: {first_line(err)}") from err


def cameras(session: Session) -> list[CameraInfo]:
    """Every camera of every stored site, by site, bus and address."""
    query = (
        select(SiteRow.name, CameraRow, BusRow.name, BusRow.port)
        .join(BusRow, CameraRow.bus_id == BusRow.id)
        .join(SiteRow, CameraRow.site_id == SiteRow.id)
        .order_by(SiteRow.name, BusRow.name, CameraRow.address)
    )
    return [
        CameraInfo(
            site=site,
            name=camera.name,
            bus=bus,
            port=port,
            address=camera.address,
            document=camera.document,
        )
        for site, camera, bus, port in session.execute(query)
    ]
