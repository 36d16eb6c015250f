"""`sitl serve --instance-base N`: fleets side by side on their own instance numbers and ports.

The options are resolved without starting SITL (``_serve_inputs``, the checks the command runs
before any instance starts), with a stand-in binary directory laid out as shared/ardupilot-sitl/.
"""

from __future__ import annotations

import argparse
import os

import pytest

from mavstealth.cli.commands.sitl import _serve_inputs
from mavstealth.model.errors import MavstealthError


@pytest.fixture
def binary(tmp_path):
    b = tmp_path / "arducopter"
    b.write_text("#!/bin/sh\n", encoding="utf-8")
    os.chmod(b, 0o755)
    for name in ("loopback_bind.so", "copter.parm"):
        (tmp_path / name).write_text("", encoding="utf-8")
    return b


def _args(binary, **kw):
    base = dict(count=None, missions=None, speedup=5.0, workdir=None, binary=str(binary), home=None, sysid_base=1,
                instance_base=0, timekeeping=False, gps_epoch=False, duration=None)
    return argparse.Namespace(**{**base, **kw})


@pytest.mark.parametrize(("instance_base", "count", "ports"), [
    (0, 2, [5760, 5770]),
    (30, 3, [6060, 6070, 6080]),
    (97, 3, [6730, 6740, 6750]),
])
def test_instance_base_numbers_the_vehicles_and_their_ports(binary, instance_base, count, ports):
    _b, vehicles, *_ = _serve_inputs(_args(binary, instance_base=instance_base, count=count))
    assert [v.instance for v in vehicles] == list(range(instance_base, instance_base + count))
    assert [v.port for v in vehicles] == ports
    assert [v.endpoint for v in vehicles] == [f"tcp:127.0.0.1:{p}" for p in ports]


def test_instance_base_beyond_99_is_refused_before_any_work(binary):
    with pytest.raises(MavstealthError, match=r"--instance-base 98 with --count 3: instance numbers beyond 99"):
        _serve_inputs(_args(binary, instance_base=98, count=3))


def test_instance_base_is_an_option_of_the_command(cli):
    r = cli("sitl", "serve", "--instance-base", "100")
    assert r.returncode == 2 and "--instance-base" in r.stderr
    r = cli("sitl", "serve", "--help")
    assert r.returncode == 0 and "--instance-base" in r.stdout
