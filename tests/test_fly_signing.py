"""`quadlink fly --signing-key`: a short lockstep flight against a signing vehicle, and what
happens with the wrong key or none (the full signing policy is a later issue)."""
from __future__ import annotations

import os

import pytest

from quadlink.companion.mission import Outcome
from quadlink.companion.offboard import fly
from quadlink.mavlink.signing import load_key

from test_fly_support import fly_config, free_udp_port


def signing_vehicle(key_file):
    from quadlink.cli.sim import make_server
    dead = free_udp_port()
    return make_server(None, "nominal", lockstep=True, signing_key_file=str(key_file),
                       api_bind_port=0, gcs_bind_port=0, api_remote_port=dead, gcs_remote_port=dead)


def test_signed_flight_completes(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(os.urandom(32).hex() + "\n")
    with signing_vehicle(key_file) as server:
        res = fly(fly_config(server.ports["api"], tmp_path / "log", duration_s=3.0, link=dict(signing_key=load_key(key_file))))
        assert server.links["api"].stats.bad_signatures == 0
    assert res.outcome is Outcome.COMPLETED, res.reason
    # every frame we sent is signed (incompat flag), as the tlog shows
    data = (tmp_path / "log" / "flight.tlog").read_bytes()
    assert data[8] == 0xFD and data[10] & 0x01


def test_unsigned_companion_is_told_why_nothing_answers(tmp_path):
    # With signing on, the vehicle does not move its replies to an address that sent only
    # unsigned frames (an unsigned HEARTBEAT is allow-listed but must not hijack the link:
    # test_reliability_signing.py), so an unsigned companion hears nothing at all.
    from quadlink.mavlink.link import ConnectError
    key_file = tmp_path / "key.hex"
    key_file.write_text(os.urandom(32).hex() + "\n")
    with signing_vehicle(key_file) as server:
        with pytest.raises(ConnectError, match="--signing-key"):
            fly(fly_config(server.ports["api"], tmp_path / "log", duration_s=3.0,
                           mission=dict(command_attempts=2), link=dict(connect_timeout_s=1.0)))
