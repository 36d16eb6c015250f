"""Fleet mapping: connection strings, endpoint patterns (no eval), fleet TOML files, errors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavstealth.model.errors import FleetError
from mavstealth.mavlink.fleet import ConnectionString, Fleet, Transport, expand_pattern
from upload_helpers import make_mission

MISSIONS = [make_mission(i, 1) for i in range(4)]


@pytest.mark.parametrize("text, transport, canonical, pymavlink, mavsdk", [
    ("udpout:127.0.0.1:14550", Transport.UDPOUT, "udpout:127.0.0.1:14550", "udpout:127.0.0.1:14550",
     "udpout://127.0.0.1:14550"),
    ("udpin:0.0.0.0:14540", Transport.UDPIN, "udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540",
     "udpin://0.0.0.0:14540"),
    ("udp:0.0.0.0:14540", Transport.UDPIN, "udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540",
     "udpin://0.0.0.0:14540"),
    ("tcp:127.0.0.1:5760", Transport.TCP, "tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760",
     "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5760", Transport.TCPIN, "tcpin:0.0.0.0:5760", "tcpin:0.0.0.0:5760",
     "tcpin://0.0.0.0:5760"),
    ("udpout://127.0.0.1:14550", Transport.UDPOUT, "udpout:127.0.0.1:14550", "udpout:127.0.0.1:14550",
     "udpout://127.0.0.1:14550"),
    ("/dev/ttyUSB0", Transport.SERIAL, "/dev/ttyUSB0,57600", "/dev/ttyUSB0", "serial:///dev/ttyUSB0:57600"),
    ("/dev/ttyACM0,115200", Transport.SERIAL, "/dev/ttyACM0,115200", "/dev/ttyACM0",
     "serial:///dev/ttyACM0:115200"),
    ("serial:/dev/ttyS1:921600", Transport.SERIAL, "/dev/ttyS1,921600", "/dev/ttyS1",
     "serial:///dev/ttyS1:921600"),
    ("COM3,57600", Transport.SERIAL, "COM3,57600", "COM3", "serial://COM3:57600"),
])
def test_connection_strings(text, transport, canonical, pymavlink, mavsdk):
    c = ConnectionString.parse(text)
    assert c.transport is transport
    assert str(c) == canonical
    assert c.pymavlink_device == pymavlink
    assert c.mavsdk_url == mavsdk
    assert ConnectionString.parse(str(c)) == c


@pytest.mark.parametrize("text, says", [
    ("", "must be a connection string"),
    ("udpout:127.0.0.1", "needs HOST:PORT"),
    ("udpout:127.0.0.1:70000", "must be in [1, 65535]"),
    ("udpout:127.0.0.1:abc", "must be an integer"),
    ("carrierpigeon:1:2", "unknown connection type"),
    ("/dev/ttyUSB0,fast", "baud rate"),
])
def test_bad_connection_strings_say_what_is_allowed(text, says):
    with pytest.raises(FleetError, match=None) as info:
        ConnectionString.parse(text, where="vehicle[2].connection")
    assert says in str(info.value) and "vehicle[2].connection" in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("pattern, variables, expected", [
    ("udpout:127.0.0.1:{14550+i}", {"i": 3}, "udpout:127.0.0.1:14553"),
    ("udpout:127.0.0.1:{14550 + 10*i}", {"i": 2}, "udpout:127.0.0.1:14570"),
    ("udpout:127.0.0.1:{(14550+i)*1-sysid+sysid}", {"i": 1, "sysid": 9}, "udpout:127.0.0.1:14551"),
    ("tcp:127.0.0.1:{5760+10*(uav-1)}", {"uav": 4}, "tcp:127.0.0.1:5790"),
    ("udpout:127.0.0.1:14550", {"i": 0}, "udpout:127.0.0.1:14550"),
    ("udpout:127.0.0.1:{-i+14550}", {"i": 5}, "udpout:127.0.0.1:14545"),
])
def test_patterns(pattern, variables, expected):
    assert expand_pattern(pattern, variables) == expected


@pytest.mark.parametrize("pattern, says", [
    ("udpout:127.0.0.1:{14550+j}", "unknown name 'j'"),
    ("udpout:127.0.0.1:{__import__('os')}", "unknown name '__import__'"),
    ("udpout:127.0.0.1:{14550+}", "ends too early"),
    ("udpout:127.0.0.1:{14550/2}", "unexpected '/'"),
    ("udpout:127.0.0.1:{(14550+i}", "missing ')'"),
    ("udpout:127.0.0.1:{}", "empty"),
    ("udpout:127.0.0.1:{14550+i", "unbalanced"),
])
def test_bad_patterns_are_refused_without_eval(pattern, says):
    with pytest.raises(FleetError) as info:
        expand_pattern(pattern, {"i": 0, "uav": 1, "sysid": 1})
    assert says in str(info.value)


@given(a=st.integers(0, 10**6), b=st.integers(-50, 50), c=st.integers(0, 40), i=st.integers(0, 255))
def test_pattern_arithmetic_agrees_with_python(a, b, c, i):
    text = f"{{{a} + {b if b >= 0 else f'({b})'} * (i - {c}) - i}}"
    assert int(expand_pattern(text, {"i": i})) == a + b * (i - c) - i


def test_fleet_from_pattern():
    fleet = Fleet.from_pattern("udpout:127.0.0.1:{21000+i}", MISSIONS)
    assert [str(e.connection) for e in fleet.entries] == [f"udpout:127.0.0.1:{21000 + k}" for k in range(4)]
    assert [e.sysid for e in fleet.entries] == [m.sysid for m in MISSIONS]
    shared = Fleet.from_pattern("udpout:127.0.0.1:21000", MISSIONS, sysid_pattern="{100+i}")
    assert len(shared.links()) == 1 and [e.sysid for e in shared.entries] == [100, 101, 102, 103]



@pytest.mark.parametrize("option", ["--endpoint", "--upload"])
def test_pattern_errors_name_the_option_they_came_from(option):
    with pytest.raises(FleetError, match=rf"^{option} for uav-01 = 'udpout:127.0.0.1:70000': port 70000"):
        Fleet.from_pattern("udpout:127.0.0.1:{70000+i}", MISSIONS, option=option)
    with pytest.raises(FleetError, match=rf"^{option}"):
        Fleet.from_pattern("udpout:127.0.0.1:{14550+j}", MISSIONS, option=option)


def test_fleet_file(tmp_path):
    f = tmp_path / "fleet.toml"
    f.write_text('[defaults]\ncompid = 1\n'
                 '[[vehicle]]\nuav = "uav-01"\nconnection = "udpout:127.0.0.1:21000"\n'
                 '[[vehicle]]\nuav = 2\nconnection = "udpout:127.0.0.1:{21000+i}"\nsysid = 42\n'
                 '[[vehicle]]\nuav = "uav-03"\nconnection = "udpout:127.0.0.1:21000"\ncompid = 1\n')
    fleet = Fleet.from_file(f, MISSIONS)
    assert [e.vehicle for e in fleet.entries] == ["uav-01", "uav-02", "uav-03"]
    assert [e.sysid for e in fleet.entries] == [1, 42, 3]
    assert str(fleet.entries[1].connection) == "udpout:127.0.0.1:21001"
    links = fleet.links()
    assert [len(v) for v in links.values()] == [2, 1]  # uav-01 and uav-03 share one link
    assert fleet.entry(MISSIONS[2]).vehicle == "uav-03"
    with pytest.raises(FleetError, match="no vehicle for this mission"):
        fleet.entry(MISSIONS[3])


@pytest.mark.parametrize("body, field, says", [
    ('[[vehicle]]\nuav = "uav-09"\nconnection = "udpout:127.0.0.1:1"\n', "vehicle[0].uav", "no mission named uav-09"),
    ('[[vehicle]]\nuav = "drone"\nconnection = "udpout:127.0.0.1:1"\n', "vehicle[0].uav", "mission name like"),
    ('[[vehicle]]\nuav = 1\nconnection = "udpout:127.0.0.1"\n', "vehicle[0].connection", "needs HOST:PORT"),
    ('[[vehicle]]\nuav = 1\nconnection = 5\n', "vehicle[0].connection", "must be a string"),
    ('[[vehicle]]\nuav = 1\nconnection = "udpout:127.0.0.1:1"\nsysid = 300\n', "vehicle[0].sysid", "[1, 255]"),
    ('[[vehicle]]\nuav = 1\nconnection = "udpout:127.0.0.1:1"\nport = 3\n', "vehicle[0].port", "unknown key"),
    ('[[vehicle]]\nuav = 1\nconnection = "udpout:127.0.0.1:1"\n'
     '[[vehicle]]\nuav = "uav-01"\nconnection = "udpout:127.0.0.1:2"\n', "vehicle[1].uav", "appears twice"),
    ('[[vehicle]]\nuav = 1\nconnection = "udpout:127.0.0.1:1"\nsysid = 5\n'
     '[[vehicle]]\nuav = 2\nconnection = "udpout:127.0.0.1:1"\nsysid = 5\n', "vehicle[1].sysid", "share link"),
    ('[vehicles]\n', "vehicles", "unknown table"),
    ('', "vehicle", "at least one"),
    ('[[vehicle]\n', "", "not valid TOML"),
])
def test_fleet_file_errors_name_file_and_field(tmp_path, body, field, says):
    f = tmp_path / "fleet.toml"
    f.write_text(body)
    with pytest.raises(FleetError) as info:
        Fleet.from_file(f, MISSIONS)
    msg = str(info.value)
    assert str(f) in msg and says in msg
    assert info.value.path == field


def test_missing_fleet_file(tmp_path):
    with pytest.raises(FleetError, match="fleet file not found"):
        Fleet.from_file(tmp_path / "nope.toml", MISSIONS)


def test_unreadable_fleet_files_name_the_file(tmp_path):
    png = tmp_path / "fleet.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(FleetError, match=f"^{png}: not a fleet TOML file"):
        Fleet.from_file(png, MISSIONS)
    with pytest.raises(FleetError, match=f"^{tmp_path}: cannot read fleet file"):
        Fleet.from_file(tmp_path, MISSIONS)
