"""A failed verify is rolled back (issue 13, security 2, uploader side): the pymavlink backend
reads the vehicle's mission before it uploads, and when the read-back of the new one differs it
uploads the previous one again, reads that back and reports the outcome."""

from __future__ import annotations

from dataclasses import replace

import pytest

from mavstealth.mavlink.protocol import ProtocolTiming
from mavstealth.mavlink.upload import UploadOptions, upload_fleet
from mavstealth.mavlink.verify import compare
from upload_helpers import fleet_for, make_mission, sim_vehicles

QUICK = ProtocolTiming(ack_timeout_s=0.25, item_timeout_s=0.1, retries=2)


def _forge_commits(vehicle, which):
    """After every commit ``which(items)`` says is to be forged, the vehicle keeps item 2 moved
    5 m up: what a vehicle with forged items would read back."""
    server = vehicle.missions
    commit = server._commit

    def forging(up, now_s):
        out = commit(up, now_s)
        items = list(server.mission)
        if which(items):
            items[2] = replace(items[2], z=items[2].z + 5.0)
            server._mission = tuple(items)
        return out

    server._commit = forging


@pytest.mark.parametrize("had_mission", [True, False], ids=["previous mission", "empty before"])
def test_failed_verify_restores_the_previous_mission(had_mission):
    new = [make_mission(1, 6)]
    old = [make_mission(1, 3, salt=7)] if had_mission else None
    with sim_vehicles(new, previous=old) as server:
        vehicle = server.vehicles[0]
        _forge_commits(vehicle, lambda items: len(items) == len(new[0].items))
        report = upload_fleet(new, fleet_for(new, server.ports), UploadOptions(timing=QUICK))
        r = report.results[0]
        assert not r.ok and r.uploaded and r.verified is False and r.mismatches
        assert r.restored is True
        assert any("previous mission" in n and "restored" in n for n in r.notes), r.notes
        expected = old[0].items if had_mission else ()
        assert compare(expected, vehicle.missions.mission) == [] and len(vehicle.missions.mission) == len(expected)
        assert report.to_dict()["vehicles"][0]["restored"] is True


def test_a_failed_restore_is_reported():
    new, old = [make_mission(1, 6)], [make_mission(1, 4, salt=3)]
    with sim_vehicles(new, previous=old) as server:
        _forge_commits(server.vehicles[0], lambda items: True)  # the restore is forged too
        r = upload_fleet(new, fleet_for(new, server.ports), UploadOptions(timing=QUICK)).results[0]
    assert not r.ok and r.verified is False and r.restored is False
    assert any("NOT restored" in n for n in r.notes), r.notes


def test_no_restore_when_asked_not_to_or_when_verified():
    new, old = [make_mission(1, 6)], [make_mission(1, 4, salt=3)]
    with sim_vehicles(new, previous=old) as server:
        vehicle = server.vehicles[0]
        _forge_commits(vehicle, lambda items: len(items) == len(new[0].items))
        r = upload_fleet(new, fleet_for(new, server.ports),
                         UploadOptions(timing=QUICK, restore_on_failure=False)).results[0]
        assert not r.ok and r.restored is None and len(vehicle.missions.mission) == len(new[0].items)
    with sim_vehicles(new, previous=old) as server:
        r = upload_fleet(new, fleet_for(new, server.ports), UploadOptions(timing=QUICK)).results[0]
        assert r.ok and r.restored is None
        assert compare(new[0].items, server.vehicles[0].missions.mission) == []
