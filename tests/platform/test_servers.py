"""The test servers' port picker keeps out of the range Ray picks its own ports from."""

from __future__ import annotations

import socket

from .servers import ephemeral_floor, free_port


def test_free_ports_are_distinct_bindable_and_below_the_ephemeral_range():
    ports = [free_port() for _ in range(50)]
    assert len(set(ports)) == len(ports)
    assert all(20_000 <= port < min(ephemeral_floor(), 32_768) for port in ports), ports
    with socket.socket() as s:
        s.bind(("", ports[-1]))


def test_a_held_port_is_never_handed_out(monkeypatch):
    with socket.socket() as held:
        held.bind(("", 0))
        held.listen()
        taken = held.getsockname()[1]
        picks = iter([taken, *range(20_000, 20_100)])  # the held port first, then free candidates
        monkeypatch.setattr("tests.platform.servers.random.randrange", lambda lo, hi: next(picks))
        port = free_port()
        assert port != taken
        assert 20_000 <= port < 20_100
